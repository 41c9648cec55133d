# How much one log's pose-graph result depends on chance: the default log as it is, and five
# copies of it with the raw odometry scaled by 1 + 1e-9 z (z standard normal per channel and
# whisk, generator seeded 1-5: a picometre-scale change to centimetre steps; the dataset name
# NAME~odometry:EPS:SEED, tslam.datasets.odometry_perturbation). graph draws no random numbers,
# but it makes thousands of accept/reject decisions, each moving the estimate the next is made
# around; the spread of the six smoothed Omegas is the spread a single log's figure carries,
# which is why the back-end is judged over many logs (graph_accuracy.yaml), never on one.
# Both front-ends on the same logs; the summary (summaries.py:graph_sensitivity) gives each
# run's Omega and loops and the spread (target <= 0.05). About 6 min of CPU on one worker.
#   tslam bench benchmarks/sweeps/graph_sensitivity.yaml --out out/bench/graph_sensitivity --workers 1
logs:
  - shrewbot-arena
  - shrewbot-arena~odometry:1e-9:1
  - shrewbot-arena~odometry:1e-9:2
  - shrewbot-arena~odometry:1e-9:3
  - shrewbot-arena~odometry:1e-9:4
  - shrewbot-arena~odometry:1e-9:5
methods: [graph]
grid:
  front_end: [submaps, map]
  noise_level: [1.0]
seeds: [0]
summary: summaries.py:graph_sensitivity
