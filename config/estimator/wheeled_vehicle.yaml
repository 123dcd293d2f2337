# EstimatorConfig overrides for wheeled vehicles (cars, wheeled robots): the "no side slip, no
# vertical speed" constraint of base_link (needs base_link -> IMU, T_base_imu, from /tf_static or
# the node's T_base_imu parameter), on the filter with and without GNSS: the velocity's direction no
# longer depends on the pose net, and while the GNSS-aided filter initialises the published motion takes
# the vehicle's direction instead of the pose net's, so degraded images do not steer it. Without GNSS
# (the camera + IMU filter; before 2026-12-24 the constraint was not applied there) it took the camera +
# IMU RPE on the 640x192 validation drives from 1.96 to 1.87 % of the step (moving objects 3.91 -> 3.65,
# illumination 2.69 -> 2.48; docs/RESULTS.md, seventeenth session).
# dynadepth eval --estimator-config config/estimator/wheeled_vehicle.yaml ...;
# benchmarks.eval_odometry --estimator-config ...; the node: -p estimator.nonholonomic_std:=0.1.
# 0.1 m/s chosen on validation seed 50 only (docs/EKF.md, "Wheeled-vehicle profile"): 0.03 made the
# vertical axis overconfident (0.32-0.37 of intervals within 1 sigma), 0.3 underconfident (0.83-0.90).
# Handheld rigs and drones violate it: leave it off there.
nonholonomic_std: 0.1
# The constraint's vertical 1-sigma of its own. Its noise is white per frame, a car's heave is a correlated motion the
# IMU follows: with 0.1 on both axes the vertical relative motion's stated covariance was 1.3-1.4x its error on the
# validation drives v640_50-53 (mean vertical (e/sigma)^2 0.76 camera + IMU, 0.72 with GNSS; test drive s100: 0.86 /
# 0.89 of the intervals within 1 sigma). Chosen where that mean is nearest 1 (docs/RESULTS.md, twenty-ninth
# session): camera + IMU 0.08 (0.98; 0.085 / 0.07 / 0.05: 0.91 / 1.17 / 1.93), with GNSS 0.04 (0.97; 0.07 / 0.05 /
# 0.03 / 0.02: 0.73 / 0.85 / 1.13 / 1.32). Test drives s100-s102, vertical 1-sigma shares: camera + IMU 0.86 / 0.73 /
# 0.68 -> 0.79 / 0.67 / 0.61 (RPE within 0.01 point), published 0.89 / 0.78 / 0.77 -> 0.82 / 0.69 / 0.71 (RPE 0.71-0.79
# -> 0.74-0.85 %). Matching the heave's variance to the constraint's innovations instead recovered the heave
# (0.056-0.086 m/s against the car's true 0.08-0.095 RMS) and left the share at 0.88: the white model, not the
# heave's size, is what over-states it.
nonholonomic_vertical_std: 0.08
gnss_nonholonomic_vertical_std: 0.04
# The constraint's direction is base_link's x axis, but a real car moves a few tenths of a degree off it
# (mounting yaw and slip: KITTI 2011_09_26_drive_0001's OXTS reads 0.087 m/s RMS sideways at 9.7 m/s, a
# 0.51 deg RMS slip angle; python -m benchmarks.oxts_lateral). Applied every frame as white noise the
# constraint cannot average that away, so the published covariances consider a 0.5 deg yaw (docs/EKF.md):
# on synth --side-slip drives the GNSS-aided sideways (e/sigma)^2 went from 9.9-27 to 0.9-1.4.
nonholonomic_yaw_std: 0.0087
# With the tracks (the default visual translation) that yaw is measured every frame: base_link's chord over the
# interval, turned back by half the gyro's turn, points along the direction of travel. A scalar Kalman filter
# learns it (estimator/mount_yaw.py; 0.0087 its prior), the constraint turns by the estimate and the covariances
# consider only its remaining 1-sigma; 0.002 rad/sqrt(s) of random walk, so that over a long drive it follows a
# real car's slip (~0.28 deg RMS, varying over seconds) instead of becoming certain. Synthetic --side-slip drives
# (mounting yaw 0.2-0.7 deg) learned to within 0.05-0.31 deg in 100 frames; on the validation drives v640_50-53
# it took the camera + IMU sideways 1-sigma share from 0.98-1.00 to 0.90-0.98 without slip and the GNSS-aided
# RPE with slip from 0.9-1.1 to 0.8-1.0 % (docs/RESULTS.md, twenty-fifth session).
# How much of that 1-sigma a relative motion's covariance takes is measured by a shadow filter with the constraint
# turned by 1e-4 rad (twenty-sixth session): the validation drives' sideways share 0.90-0.98 -> 0.76-0.83.
nonholonomic_yaw_estimate: true
nonholonomic_yaw_walk: 0.002
# The camera + IMU filter on a car (eighteenth session, chosen on the 640x192 validation drives v640_50-53,
# docs/RESULTS.md): a chi^2 gate on the visual update (6 dof, 99.9 %): the IMU prior, held by the
# constraint, keeps frames whose tracks' translation is far off (a depth net misjudging one frame's scale
# under occluders or an exposure jump); it never fired on clean validation images. With it, a smaller
# unmodelled acceleration than the default 0.3 (a car's motion is smooth). Camera + IMU RPE mean 1.87 ->
# 1.83 % clean, 3.65 -> 3.18 % under moving objects, 2.48 -> 2.30 % with illumination changes.
nis_gate: 22.46
unmodelled_accel: 0.2
# While the alignment window fills (the first 2 s), the published translation of the newest interval from a
# solve of the window so far once it holds 6 intervals: the tracks smoothed through the IMU, past frames only;
# the start itself is unchanged (nineteenth session, the same validation drives): camera + IMU RPE 1.83 -> 1.79 %
# clean, 3.18 -> 2.83 % under moving objects, 2.30 -> 2.28 % with illumination changes (3 / 4 / 8 intervals:
# 1.82 / 1.81 / 1.81 clean, 2.76 / 2.80 / 2.92 moving objects, 2.40 / 2.39 / 2.27 illumination).
align_smooth_min_intervals: 6
