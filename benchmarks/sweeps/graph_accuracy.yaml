# The pose-graph back-end on touch: accuracy and time per whisk, both front-ends (front_end:
# submaps, the keyframe-submap loop closures; map, scan-to-map matching with degeneracy-aware
# information, tslam.backends.touch_map) side by side on the 10 evaluation logs of the default
# setting (arena shrewbot-arena, array shrewbot, tactile attention, 2857 whisks; simulator seeds
# 2013 = the default log, 2014, ..., 2022: each a different trajectory and odometry noise),
# lambda = 1, the back-end's defaults otherwise. graph draws no random numbers: one run per log
# and front-end (seed 0). The summary (summaries.py:graph_accuracy) gives, per front-end, each
# log's smoothed and online Omega and E, zeta, the online NEES, loops, time and CPU per whisk,
# their medians against the targets (smoothed Omega median <= 0.3, never > 1; <= 5 ms per whisk;
# <= 20 s CPU per log), and figures of the default log. About 10 min of CPU on one worker.
#   tslam bench benchmarks/sweeps/graph_accuracy.yaml --out out/bench/graph_accuracy --workers 1
# Tuning on other logs (simulator seeds 3-8) with other settings: the options override the file's
#   tslam bench benchmarks/sweeps/graph_accuracy.yaml --out out/tune --workers 1 \
#     --log shrewbot-arena@3 --log shrewbot-arena@4 --grid front_end=map --grid point_sigma_m=0.02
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
grid:
  front_end: [submaps, map]
  noise_level: [1.0]
seeds: [0]
summary: summaries.py:graph_accuracy
