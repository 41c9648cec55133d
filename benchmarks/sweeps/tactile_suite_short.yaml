# The tactile suite at its full breadth on short logs: tactile_suite.yaml's 5 worlds x 2
# behaviours x 10 evaluation seeds = 100 logs, each of 300 whisks (about 6.5 simulated minutes)
# instead of 2857, every method on every log (dead reckoning, pf with one realisation, graph).
# The largest run of the suite that fits this machine's share (2 cores shared by 7 jobs); zeta
# at 30 min is undefined on logs this short (the leaderboard shows "-"). Run from the
# repository root:
#   tslam bench benchmarks/sweeps/tactile_suite_short.yaml --out out/suite-short --workers 1
#   tslam leaderboard out/suite-short --figure out/suite-short/omega.png
suite:
  worlds: [shrewbot-arena, cluttered-arena, l-room, hex-room, building]
  behaviours: [attention, exploration]
  whisks: 300
  tuning_seeds: [1, 2, 3]
  evaluation_seeds: [101, 102, 103, 104, 105, 106, 107, 108, 109, 110]
  run: evaluation
methods: [dead-reckoning, pf, graph]
settings:
  # a map over the whole building (9 m x 8 m); the other worlds fit in it as in the default 4 m
  pf: {extent_m: 10.0}
grid:
  noise_level: [1.0]
realisations: 1
seed: 2026
out: ../../out/suite-short
