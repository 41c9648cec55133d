description: >-
  The other reading of the paper for full SLAM: the free tip points score a particle too
  (free_weight 1), N_P = 468.
provenance: >-
  The default before; on the tuning logs it made full SLAM worse than its input on every run,
  and on the default log Omega and zeta are both below 1 in 0 of 10 (benchmarks/sweeps/pf_slam_free_scored.yaml).
extends: paper-slam
methods:
  pf:
    free_weight: 1.0
