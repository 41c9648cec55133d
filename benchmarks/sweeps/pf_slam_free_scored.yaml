# Full tSLAM with the free points scored too (preset slam-free-scored: the other reading of the
# paper), N_P = 468, lambda = 1. Filter seeds 0-9 on the default log (shrewbot-arena, 2857
# whisks, simulator seed 2013): the log is the same in every run, the filter's random numbers
# differ. Pass: Omega < 1 and zeta(1800 s) < 1 in at least 9 of 10 runs, on the online output
# (the highest-posterior particle at each whisk).
#   tslam bench benchmarks/sweeps/pf_slam_free_scored.yaml --out out/bench/pf_slam_free_scored
logs: [shrewbot-arena]
methods: [pf]
preset: slam-free-scored
settings:
  pf: {n_particles: 468}
grid:
  noise_level: [1.0]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
summary: summaries.py:slam
