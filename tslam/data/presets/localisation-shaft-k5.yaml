description: >-
  localisation-shaft with the sampled optimal proposal: 5 motion samples per particle, one kept
  in proportion to its likelihood (500 likelihoods per whisk at N_P = 100).
provenance: >-
  Compared on the tuning logs @7-@10, 8 filter seeds each, against localisation-shaft: lower
  median E on all four, as many runs over 0.3 m (13 of 32) (docs/experiments.md, 2026-12-13, session 8;
  benchmarks/sweeps/pf_localisation_shaft_k5.yaml).
extends: localisation-shaft
methods:
  pf:
    proposal_samples: 5
