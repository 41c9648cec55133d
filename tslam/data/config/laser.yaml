# Settings for CARMEN laser logs (tslam.laser.load_config). Nothing in the code is fitted to one
# log, and most values here are physical (laser noise, robot speed). Be warned: the graph's
# loop-closure scale and the filter's noise and particle count were chosen among a handful of
# variants scored on the Intel log itself (docs/real_data.md); only a second real log with
# reference relations would check them.
# Another file of the same shape: tslam.sources.laser_source(log, config=tslam.laser.load_config(path)).
# tslam run and tslam bench take the backends: settings below as the defaults for laser logs.

# Nominal odometry noise per step (m, m, rad), the back-ends' prior on raw odometry.
odometry_sigma: [0.05, 0.05, 0.02]

front_end:
  beam_stride: 2          # contacts from every 2nd beam
  min_range_m: 0.05       # shorter readings are dropped
  max_range_m: null       # null: the scan's own maximum range marks a no-return
  contact_max_range_m: 12.0  # contacts from returns within 12 m (the scan matcher sees all)
  free_beam_stride: 6     # free points along every 6th beam
  free_spacing_m: 0.3
  free_start_m: 0.3
  free_stop_m: 0.2        # stop this short of a return
  free_max_range_m: 6.0   # along no-returns and long returns, free space up to 6 m
  match_beam_stride: 1    # the scan matcher sees every beam

scan_odometry:
  submap_keyframes: 20
  keyframe_distance_m: 0.1
  keyframe_angle_rad: 0.1
  point_spacing_m: 0.03
  voxel_m: 0.03
  normal_neighbours: 2
  normal_max_gap_m: 0.3
  max_correspondence_m: 0.5
  min_correspondence_m: 0.1
  coarse_iterations: 4
  iterations: 12
  huber_m: 0.03
  residual_sigma_m: 0.03
  prior_scale: 3.0
  min_pairs: 20
  sigma_m: 0.005
  sigma_rad: 0.003

backends:
  dead-reckoning: {}
  # The particle filter with a scan-matched proposal (GMapping's idea, one match per step):
  # particles move by the refined increment plus motion_noise_scale x its sigma.
  pf:
    proposal: scan-match
    n_particles: 30
    resample: neff
    neff_threshold: 0.5
    motion_noise_scale: 0.5
    extent_m: 100.0         # to start with: the maps grow by whole tiles where the robot goes
    grow_map: true          # (a building larger than 100 m, or a start at its edge)
    resolution_m: 0.05      # a laser's few-centimetre noise
    tile_cells: 32
    p_prior: 0.3
    r_blob: 0.05
    n_blob: 1
    blob_strength: 1.0
    free_strength: 0.4
    free_weight: 1.0        # free beam points score too (the whisker default, 0, is for touch)
    likelihood_floor: 0.05
  # The pose graph on scan-matched odometry factors, loop closures at laser scale: keyframes
  # every 40 scans, submaps of 40 scans matched against +-30 scans around an earlier keyframe
  # on a 10 cm likelihood field. The search window is 3 sigma of the relative pose's own
  # covariance; its bounds (0.1-4 m, 0.03-0.5 rad) only bound the work of one search, so that
  # a loop back after metres and tens of degrees of drift is still searched whole.
  # Chosen on Intel and the synthetic buildings of tests/test_laser_loops.py; MIT CSAIL and the
  # Freiburg clinic only check them (docs/real_data.md).
  graph:
    # Loop closures between keyframe submaps (the touch default, map, is for whisker logs).
    front_end: submaps
    odometry_source: scan-match
    keyframe_interval: 40
    submap_steps: 40
    reference_steps: 30
    submap_voxel_m: 0.05
    free_voxel_m: 0.2
    field_resolution_m: 0.1
    field_sigma_m: 0.1
    icp_max_distance_m: 0.2
    overlap_distance_m: 0.1
    point_sigma_m: 0.05
    match_covariance: hessian
    loop_min_gap: 300
    near_m: 1.0
    overlap_reach_m: 5.0    # laser submaps overlap up to a few metres apart (Intel's loops: 4 m)
    max_candidates: 1
    search_xy_min_m: 0.1
    search_xy_max_m: 4.0
    search_theta_min: 0.03
    search_theta_max: 0.5
    distinct_xy_m: 0.3
    distinct_theta: 0.2
    min_score: 0.3
    min_overlap: 0.4
    # The relative pose's covariance from iSAM2's joint marginal of the two poses: the window
    # and the innovation gate as wide as the estimate is unsure, not the marginals' sum.
    relative_covariance: joint
    # A match is scored over what the reference observed (its contacts and the free points
    # along its beams, laid 0.3 m apart by the front-end: free_spacing_m), so that a source
    # seeing round a corner the reference never saw is not pulled along the corridor into it.
    match_region: observed
    observed_radius_m: 0.3
    # Corridors make a match's runner-up nearly tie its best: such a match is held until
    # another keyframe's loop agrees with its best peak and with no other pairing of peaks.
    ambiguous_loops: group
    # A runner-up joined to the best by scores no lower than its own is the best peak's
    # shoulder (a corridor's slide along itself), not a second hypothesis: such a held match
    # needs only another loop that agrees with its best. Look-alike places have a valley
    # between their peaks and still need the unique pairing. Chosen on Intel and nine synthetic
    # loops (docs/experiments.md, session 13).
    runner_up_shoulders: same-peak
    map_extent_m: null
    map_resolution_m: 0.05
