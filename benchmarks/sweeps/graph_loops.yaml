# The loops the pose-graph back-end adds on a whole log, against the truth: is the tactile
# matcher's bias on ground-truth submaps (benchmarks/bench_match_bias.py: 3-12 cm short along
# j -> k) in the loops it adds, and how much does the smoothed path shrink? graph with its
# defaults at lambda = 1 on the default log (graph draws no random numbers: one run per log).
#   tslam bench benchmarks/sweeps/graph_loops.yaml --out out/bench/graph_loops
logs: [shrewbot-arena]
methods: [graph]
grid:
  noise_level: [1.0]
seeds: [0]
summary: summaries.py:added_loops
