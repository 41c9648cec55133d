# Mapping only (the paper's section III-B): lambda = 0, the input is the ground truth, so one
# run is all there is. The summary compares the final map's cells within 20 mm of a true surface
# and within 0.15 m of the path with the swept free cells over 60 mm from any surface. Pass: the
# surface cells darker than p_prior on average, the free ones lighter.
#   tslam bench benchmarks/sweeps/pf_mapping.yaml --out out/bench/pf_mapping
logs: [shrewbot-arena]
methods: [pf]
preset: paper-mapping
grid:
  noise_level: [0.0]
seeds: [0]
summary: summaries.py:mapping
