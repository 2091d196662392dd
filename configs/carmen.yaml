# EKF-SLAM on real 2D laser logs in CARMEN format (e.g. the Freiburg 079 log): a SICK LMS,
# 180 deg at 0.5 deg, ~4 scans/s, people walking by, no vertical scanner.
#   pcslam slam LOG --config configs/carmen.yaml
# Measured on FR079 with odometry corrupted by 2 %/1 deg per m (scripts/bench/carmen.py).
features:
  pillars: false          # legs of people and chairs look like thin pillars
  # FR079 was measured with 40 (20 readings at its 0.5 deg); the default's 20 is not
  # measured there.
  ransac_consensus: 40
slam:
  odometry: fused         # wheels + scan matching, information-weighted
  # FR079 was measured with 5 sightings before a landmark enters; at the default's 3 the
  # slow test_fr079_map_shape_agrees_with_the_reference_map fell to 92.2 % (Sim(2)
  # agreement, target 93 %).
  promote_after: 5
  # The scan matcher's increments fused with the wheels', as FR079 was measured: the pose
  # model's online jitter estimate differences successive increments twice, which
  # assumes the robot's acceleration barely changes between scans (true at 40 Hz and
  # measured at 10 Hz; not measured at FR079's ~4 Hz, nor the pose model there).
  icp_model: increment
  # Learning the wheels' scale and heading bias from the scan matches makes the map true
  # to its scans' scale, but not better on every seed: agreement 83.5 / 80.1 / 83.3 %
  # against 92.4 / 89.6 / 87.2 % on seeds 0 / 1 / 2, smoothed RPE 10 m better on seed 0
  # only (README, Real logs: what sets the agreement, 2026-12-17).
  wheel_calibration: false
  # Every scan, as FR079 was measured (the default 0.1 s would step at every scan of a
  # steady 4 Hz log too, but not after a shorter gap between two scans).
  step_period: 0.0
  alpha_trans: 0.015      # m per m: the drift is a few % of distance, not the 8 % default
  alpha_rot: 0.05         # rad per rad turned
  alpha_trans_rot: 0.02   # rad per m: ~1 deg/m heading drift
  # The wheel model FR079 was measured with (the defaults' since 2026-12-22 are the
  # simulated wheels' slip law and the sweep's deskew, not measured there).
  heading_slip: [0.0, 0.0]
  along_slip: [0.0, 0.0]
  side_slip: true  # a real robot skids sideways too: the classic sigma across the track
  deskew_motion: last
  deskew_icp: false
  line_sigma_floor: [0.03, 0.015]  # cluttered real walls: no line better than 3 cm / 0.9 deg
icp:
  # KISS-ICP's own point-to-point registration: on FR079 the point-to-line Gauss-Newton
  # (the default, made for the simulator's clean walls) gave ATE 0.57 m against 0.23 m
  # (seed 0), and occupancy agreement 48 % against 75 %.
  registration: point_to_point
  # Cluttered real walls: accept rougher local line fits (for the covariance), and few of
  # them, before a scan match counts as failed. With 15 a doorway at the end of the log
  # failed a dozen matches in a row and the heading drifted 8 deg (ATE 0.23 -> 0.16 m).
  line_max_flatness: 0.3
  min_correspondences: 8
  # A 360-beam scan has few points to spare: the covariance from all of them (the FR079
  # figures here were measured so; the simulator's 1,081-beam scans use every other).
  cov_stride: 1
  # Never keep the wheel guess along a direction the covariance calls blind (the
  # simulator's corridor needs it, README "Following the guess"). On FR079, with the
  # corrupted odometry as the guess, keeping it cost the map: bench carmen.py, seed 0,
  # 2026-12-17, agreement 80.8 % at the default 0.02 against 92.4 % at 0 (smoothed +
  # loops ATE 0.100 against 0.071 m). Why (how often it fires there) was not measured.
  follow_guess_sigma: 0
mapping:
  # The whole run re-solved with every association the filter made (pcslam.ekf.smoother):
  # RPE over 1 m 2.7 -> 1.7 cm, over 10 m 11.6 -> 8.8 cm on FR079 (seed 0).
  poses: smoothed
loops:
  # ... and with loop closures matched between the scans of revisited places (two
  # rounds, Cauchy 10 sigma): FR079 occupancy agreement 92.4 / 89.6 / 87.2 % on seeds
  # 0 / 1 / 2 re-measured 2026-12-17 (89.0 / 88.7 / 83.6 % the day before, in an earlier
  # environment) with the scans' beams 0.5 deg apart (91.3 / 87.7 / 84.1 % when the reader
  # spread them 180/359 deg apart; smoothed without loops then: 80.1 / 63.6 / 61.2 %),
  # ~3 min more on the whole log.
  enabled: true
  # The closures' registration covariance as it is, not 10x (the simulator's default).
  # Measured with the earlier beam spacing: 87.2 / 84.6 / 81.3 % with 10,
  # 89.4 / 87.6 / 80.4 % with 3; 40 gave 84.6 % on seed 0.
  cov_scale: 1.0
