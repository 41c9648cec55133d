description: >-
  The best localisation model: pf scoring the whole shaft of each whisker against the true
  geometry's signed distance (localisation_model clearance), tempered to 0.3, the weighted-mean
  pose as output, N_P = 100.
provenance: >-
  Chosen on the tuning logs shrewbot-arena@7 and @8 (8 filter seeds each), never on the default
  log (docs/experiments.md, 2026-12-13, sessions 6 and 7). Measured on the default log at lambda = 1,
  filter seeds 0-9: E 36.7 mm, excursions over 0.3 m in 3 of 10 (benchmarks/sweeps/pf_localisation_shaft.yaml); over 20 seeds 11 of 20 (benchmarks/sweeps/pf_particles.yaml).
methods:
  pf:
    mode: localisation
    n_particles: 100
    localisation_model: clearance
    likelihood_gain: 0.3
    resample: neff
    contact_sigma_m: 0.015
    contact_floor: 0.05
    free_weight: 0.05
    free_sigma_m: 0.02
    free_floor: 0.1
    output: mean
