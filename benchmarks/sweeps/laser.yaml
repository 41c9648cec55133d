# The real-log benchmark: dead reckoning, scan matching, pf and graph on CARMEN logs with the
# settings of tslam/data/config/laser.yaml (the source gives them: the backends: section), each
# scored on the log's Kümmerle relations where it has them (Intel's ship with it; a path's are
# the .relations file beside it) and on every log by what needs no reference: the graph's loops
# (tried, added, rejected and why, their residuals after smoothing) and the poses' free-space
# contradiction. pf is stochastic: seeds 0-2, its row the median run; the others run once.
# Tuning and evaluation: every laser setting was chosen on Intel (the tuning log); MIT CSAIL and
# the Freiburg clinic only check them (docs/real_data.md). The summary
# (tslam.report.laser_benchmark:summarise) writes bench_<log>.json, .md, _maps.png and
# _backend_maps.png per log and bench_laser.json and .md across them into the sweep folder
# (the stored copies: benchmarks/results/). About 6 min of CPU on one worker.
#   tslam bench benchmarks/sweeps/laser.yaml --out out/bench/laser --workers 1
# Any CARMEN logs instead (the options override the file's):
#   tslam bench benchmarks/sweeps/laser.yaml --out out/bench/mine --log my.clf --log other.clf.bz2
logs:
  - intel
  - mit-csail
  - fr-clinic
methods: [dead-reckoning, scan-matching, pf, graph]
seeds: [0, 1, 2]
summary: tslam.report.laser_benchmark:summarise
