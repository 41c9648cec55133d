description: >-
  The back-ends' settings for CARMEN laser logs (a scan-matched proposal for pf, scan-matched
  odometry and laser-scale loop closures for graph); laser logs get them by default.
provenance: >-
  The backends section of tslam/data/config/laser.yaml, read from that file. The graph's
  loop-closure scale and pf's noise and particle count were chosen among a handful of variants
  scored on the Intel log itself (docs/real_data.md).
methods_from_laser_config: true
