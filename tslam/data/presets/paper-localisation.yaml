description: >-
  The paper's localisation test: pf on the true map (feathered +-50 mm), N_P = 100, each whisk's
  tips scored on the feathered map, the highest-posterior particle as output.
provenance: >-
  Pearson et al., ICRA 2013, section III (pf's defaults are the paper's settings). Measured on
  the default log at lambda = 1 over filter seeds 0-9: E 422 mm, track lost in 10 of 10
  (benchmarks/sweeps/pf_localisation.yaml).
methods:
  pf:
    mode: localisation
    n_particles: 100
