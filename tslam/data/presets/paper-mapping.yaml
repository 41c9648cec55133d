description: >-
  The paper's mapping-only test: pf with one particle on the true path (lambda defaults to 0
  in this mode).
provenance: >-
  Pearson et al., ICRA 2013, section III (benchmarks/sweeps/pf_mapping.yaml:
  surface cells mean p 0.98, free interior 0.06, prior 0.1).
methods:
  pf:
    mode: mapping
