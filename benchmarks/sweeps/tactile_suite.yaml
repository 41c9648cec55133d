# The tactile SLAM benchmark suite: 5 worlds x 2 behaviours x 10 evaluation seeds = 100 logs of
# 2857 whisks (62 simulated minutes each), every method on every log. The tuning seeds are named
# beside the evaluation seeds and never overlap them: tune on `run: tuning` (3 seeds), then
# report on the evaluation seeds, which no setting was chosen on. Run from the repository root:
#   tslam bench benchmarks/sweeps/tactile_suite.yaml --out out/suite
#   tslam table out/suite --format md
# Each log is simulated once (cached under $TSLAM_CACHE) as sim:WORLD:BEHAVIOUR:WHISKS@SEED.
# The three original arenas use the per-whisk odometry model, the rooms and the building the
# motion model with the Shrewbot calibration (docs/simulator.md); a world chooses its own.
# Long: 100 logs x (dead reckoning + 3 pf realisations + graph) runs. --max-steps 300 gives a
# quick look.
suite:
  worlds: [shrewbot-arena, cluttered-arena, l-room, hex-room, building]
  behaviours: [attention, exploration]
  whisks: 2857
  tuning_seeds: [1, 2, 3]
  evaluation_seeds: [101, 102, 103, 104, 105, 106, 107, 108, 109, 110]
  run: evaluation
methods: [dead-reckoning, pf, graph]
settings:
  # a map over the whole building (9 m x 8 m); the other worlds fit in it as in the default 4 m
  pf: {extent_m: 10.0}
grid:
  noise_level: [1.0]
realisations: 3
seed: 2026
out: ../../out/suite
