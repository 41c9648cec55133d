# Localisation (the paper's section III-A) with the paper's settings: the true map (feathered
# +-50 mm), lambda = 1, N_P = 100. Filter seeds 0-9 on the default log (shrewbot-arena, 2857
# whisks, simulator seed 2013): the log is the same in every run, the filter's random numbers
# differ. Pass: no run's largest unaligned position error reaches 0.3 m and the median E is
# under 40 mm (the paper: 37 mm against 1260 mm at the input).
#   tslam bench benchmarks/sweeps/pf_localisation.yaml --out out/bench/pf_localisation
logs: [shrewbot-arena]
methods: [pf]
preset: paper-localisation
grid:
  noise_level: [1.0]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
summary: summaries.py:localisation
