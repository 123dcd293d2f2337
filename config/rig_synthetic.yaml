# Synthetic KITTI-like rig used by `dynadepth synth` (dynadepth_core/data/synthetic/rig.py).
# Frames: base_link = imu_link (x forward, y left, z up, like KITTI's OXTS); the camera is the
# left colour camera (KITTI image_02), optical frame x right, y down, z forward. The IMU sits
# 0.93 m above the road, so p_bc_m[2] = 0.72 puts the camera 1.65 m above the road (KITTI).
# Intrinsics are not set here: they are KITTI's P_rect_02 (fx = fy = 721.5377, cx = 609.5593,
# cy = 172.854 at 1242 x 375) scaled to the requested image size.

# Camera centre in the IMU frame [m]: forward, left, up.
p_bc_m: [1.08, -0.06, 0.72]
# Extra camera mount rotation relative to a perfect forward-looking mount, roll/pitch/yaw about
# the IMU's x/y/z axes [deg]; non-zero so that the IMU is rotated from the camera.
mount_rpy_deg: [0.6, 1.2, -0.8]
# Right camera (KITTI image_03) offset along the left camera's x axis [m] (KITTI: 0.54 m).
baseline_m: 0.54
# Noise of the GNSS-like speed reported as the twist covariance of /ground_truth/odom [m/s].
gnss_speed_std_mps: 0.05
# Continuous-time IMU noise densities (dynadepth_core.imu.types.ImuNoise), near an OXTS RT3003:
imu_noise:
  gyro_noise: 1.7e-4      # gyro white noise [rad/s/sqrt(Hz)]
  accel_noise: 2.0e-3     # accelerometer white noise [m/s^2/sqrt(Hz)]
  gyro_bias_rw: 2.0e-6    # gyro bias random walk [rad/s^2/sqrt(Hz)]
  accel_bias_rw: 3.0e-4   # accelerometer bias random walk [m/s^3/sqrt(Hz)]
