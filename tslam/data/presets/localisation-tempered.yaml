description: >-
  Localisation on the paper's feathered map with each whisk's likelihood tempered to the power
  0.2 and resampling on low N_eff.
provenance: >-
  Chosen on two other simulated logs (shrewbot-arena@7 and @8, 5 filter seeds each), never on
  the default log (docs/experiments.md, 2026-12-13). Measured on the default log,
  filter seeds 0-9: E 54 mm, excursions over 0.3 m in 8 of 10 (benchmarks/sweeps/pf_localisation_tempered.yaml).
methods:
  pf:
    mode: localisation
    n_particles: 100
    likelihood_gain: 0.2
    resample: neff
