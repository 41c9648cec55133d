description: >-
  The paper's full tSLAM: pf with one contact-probability map per particle, N_P = 468 (the
  paper's figure), only the contacts score a particle.
provenance: >-
  Pearson et al., ICRA 2013, section III. Measured on the default log at lambda = 1 over filter
  seeds 0-9: Omega median 0.50, Omega and zeta(30 min) both below 1 in 9 of 10
  (benchmarks/sweeps/pf_slam.yaml).
methods:
  pf:
    mode: slam
    n_particles: 468
