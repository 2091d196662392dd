# EKF-SLAM on real 2D laser logs in CARMEN format (e.g. the Freiburg 079 log): a SICK LMS,
# 180 deg at 0.5 deg, ~4 scans/s, people walking by, no vertical scanner.
#   pcslam slam LOG --config configs/carmen.yaml
# Measured on FR079 with odometry corrupted by 2 %/1 deg per m (scripts/bench/carmen.py).
features:
  pillars: false          # legs of people and chairs look like thin pillars
slam:
  odometry: fused         # wheels + scan matching, information-weighted
  # FR079 was measured with 5 sightings before a landmark enters (at the default's 3 the
  # slow test_fr079_map_shape_agrees_with_the_reference_map misses its target).
  promote_after: 5
mapping:
  # The whole run re-solved with every association the filter made (pcslam.ekf.smoother),
  # with the loop closures of experimental.loops.
  poses: smoothed
experimental:
  features:
    lines:
      # FR079 was measured with 40 (20 readings at its 0.5 deg); the default's 20 is not
      # measured there.
      consensus: 40
  slam:
    fusion:
      # The scan matcher's increments fused with the wheels', as FR079 was measured: the
      # pose model's online jitter estimate differences successive increments twice,
      # which assumes the robot's acceleration barely changes between scans (not
      # measured at FR079's ~4 Hz).
      model: increment
      # Learning the wheels' scale and heading bias from the scan matches makes the map
      # true to its scans' scale, but not better on every seed.
      wheel_calibration: false
    schedule:
      # Every scan, as FR079 was measured (the default 0.1 s would step at every scan of
      # a steady 4 Hz log too, but not after a shorter gap between two scans).
      step_period: 0.0
    motion:
      alpha_trans: 0.015      # m per m: the drift is a few % of distance, not the 8 % default
      alpha_rot: 0.05         # rad per rad turned
      alpha_trans_rot: 0.02   # rad per m: ~1 deg/m heading drift
      # The linear wheel model FR079 was measured with (the defaults are the simulated
      # wheels' slip law, not measured there).
      heading_slip: [0.0, 0.0]
      along_slip: [0.0, 0.0]
      side_slip: true  # a real robot skids sideways too: the classic sigma across the track
    deskew:
      motion: last
      icp: false
    association:
      line_sigma_floor: [0.03, 0.015]  # cluttered real walls: no line better than 3 cm / 0.9 deg
  scan_matching:
    # KISS-ICP's own point-to-point registration: the point-to-line Gauss-Newton (the
    # default, made for the simulator's clean walls) lost FR079's accuracy and its
    # occupancy agreement.
    registration: point_to_point
    # Cluttered real walls: accept rougher local line fits (for the covariance), and few
    # of them, before a scan match counts as failed (with more, a doorway at the end of
    # the log failed a dozen matches in a row and the heading drifted).
    line_max_flatness: 0.3
    min_correspondences: 8
    # A 360-beam scan has few points to spare: the covariance from all of them.
    cov_stride: 1
    # Never keep the wheel guess along a direction the covariance calls blind: on FR079,
    # with the corrupted odometry as the guess, keeping it cost the map.
    follow_guess_sigma: 0
  loops:
    # Loop closures matched between the scans of revisited places (two rounds, Cauchy 10
    # sigma) for the smoother.
    enabled: true
    # The closures' registration covariance as it is, not 10x (the simulator's default).
    cov_scale: 1.0
