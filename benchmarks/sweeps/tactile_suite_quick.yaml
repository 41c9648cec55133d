# A quick look at the tactile suite (tactile_suite.yaml): the same 5 worlds x 2 behaviours, 1000
# whisks (about 22 simulated minutes) and 2 of its evaluation seeds, one pf realisation.
#   tslam bench benchmarks/sweeps/tactile_suite_quick.yaml --out out/suite-quick
#   tslam leaderboard out/suite-quick --figure out/suite-quick/omega.png
suite:
  worlds: [shrewbot-arena, cluttered-arena, l-room, hex-room, building]
  behaviours: [attention, exploration]
  whisks: 1000
  tuning_seeds: [1, 2, 3]
  evaluation_seeds: [101, 102]
  run: evaluation
methods: [dead-reckoning, pf, graph]
settings:
  # a map over the whole building (9 m x 8 m); the other worlds fit in it as in the default 4 m
  pf: {extent_m: 10.0}
grid:
  noise_level: [1.0]
realisations: 1
seed: 2026
out: ../../out/suite-quick
