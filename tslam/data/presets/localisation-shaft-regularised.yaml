description: >-
  localisation-shaft with a jitter after each resampling that keeps the cloud's mean and
  covariance (regularise_bandwidth 0.2).
provenance: >-
  Chosen on the tuning logs @7-@16 (28 and 23 of 80 runs over 0.3 m against 34 for
  localisation-shaft); on the default log afterwards worse: E 57 mm, 5 of 10 over 0.3 m
  (docs/experiments.md, 2026-12-13, session 9; benchmarks/sweeps/pf_localisation_shaft_regularised.yaml). An option measured beside the selection, not the selection.
extends: localisation-shaft
methods:
  pf:
    regularise_bandwidth: 0.2
