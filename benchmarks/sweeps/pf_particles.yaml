# Localisation with the shaft model by particle count: is "never 0.3 m off" a matter of N_P? The
# shaft-model localisation condition (preset localisation-shaft, default log, lambda = 1) with
# only n_particles changed, over filter seeds 0-19 (the log is the same in every run). The
# summary gives, per count, the median E, the runs whose largest unaligned position error
# reaches 0.3 m, the runs with omega_n > 1 at the last whisk (the paper's reading) and how often
# the truth lies outside the filter's own 99.9 % region (0.1 % for a consistent filter), and a
# figure (pf_particles.png). About 30 min on 2 cores; --realisations 5 takes seeds 0-4.
#   tslam bench benchmarks/sweeps/pf_particles.yaml --out out/bench/pf_particles
logs: [shrewbot-arena]
methods: [pf]
preset: localisation-shaft
grid:
  n_particles: [100, 300, 1000, 3000]
  noise_level: [1.0]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
summary: summaries.py:pf_particles
