# What limits the pose graph on touch: which loops it finds, or how well they are measured? On
# the 10 evaluation logs (graph_accuracy.yaml's; lambda = 1) the graph back-end runs once with
# the submaps front-end, keeping its batch smoother's inputs in the run (record_smoother_inputs);
# the summary (summaries.py:loop_oracle) then solves that smoother again from each run's folder
# over the same added loops with parts of each loop's measurement replaced by the truth, and
# reports the smoothed Omega of each variant:
#   measured (the loops as added); no_loops (dead reckoning, Omega 1); true (every loop's z the
#   true relative pose, information unchanged); true_plus_noise (the true z moved by a draw from
#   the loop's own covariance, generator seeded by the log's simulator seed); true_translation,
#   true_heading (one part true); along_removed (the error along j -> k removed: the matcher's
#   overlap bias); along_dropped (no information along j -> k), along_dropped_true_heading,
#   along_dropped_true_heading_across; turn_dropped (no information along the turn about the
#   wall's centre, a circular wall's blind direction); good_only (loops within 0.1 m of the
#   truth); far_dropped (loops under far_gap whisks apart); obstacle_far_true (none of the
#   back-end's loops: one true loop, sigmas 2 cm, 2 cm, 0.03 rad, per keyframe that touched an
#   obstacle to the nearest such keyframe at least far_gap whisks older within 0.15 m),
#   obstacle_far_true_polygons, obstacle_far_true_circles, measured_plus_obstacle_far_true.
# Also per log the loops' error along j -> k by gap and the share of their squared error along
# the turn. The map front-end's loops have rank-deficient information (no covariance to draw
# true_plus_noise from), so the oracle runs the submaps front-end. About 9 min of CPU on one
# worker: some 36 s per log for its run, then 16 s per log for the summary's re-solves.
#   tslam bench benchmarks/sweeps/graph_loop_oracle.yaml --out out/bench/graph_loop_oracle --workers 1
logs:
  - shrewbot-arena
  - shrewbot-arena@2014
  - shrewbot-arena@2015
  - shrewbot-arena@2016
  - shrewbot-arena@2017
  - shrewbot-arena@2018
  - shrewbot-arena@2019
  - shrewbot-arena@2020
  - shrewbot-arena@2021
  - shrewbot-arena@2022
methods: [graph]
settings:
  graph: {front_end: submaps, record_smoother_inputs: true}
grid:
  noise_level: [1.0]
seeds: [0]
summary: summaries.py:loop_oracle
