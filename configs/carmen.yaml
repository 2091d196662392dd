# EKF-SLAM on real 2D laser logs in CARMEN format (e.g. the Freiburg 079 log): a SICK LMS,
# 180 deg at 0.5 deg, ~4 scans/s, people walking by, no vertical scanner.
#   pcslam slam LOG --config configs/carmen.yaml
# Measured on FR079 with odometry corrupted by 2 %/1 deg per m (scripts/bench/carmen.py).
features:
  pillars: false          # legs of people and chairs look like thin pillars
slam:
  odometry: fused         # wheels + scan matching, information-weighted
  alpha_trans: 0.015      # m per m: the drift is a few % of distance, not the 8 % default
  alpha_rot: 0.05         # rad per rad turned
  alpha_trans_rot: 0.02   # rad per m: ~1 deg/m heading drift
  line_sigma_floor: [0.03, 0.015]  # cluttered real walls: no line better than 3 cm / 0.9 deg
icp:
  # Cluttered real walls: accept rougher local line fits, and fewer of them, before a
  # scan match counts as failed (with the defaults ~60 % of FR079's matches fail).
  line_max_flatness: 0.3
  min_correspondences: 15
