# IMU noise for KITTI raw's OXTS RT3003 GNSS/INS (the 100 Hz oxts/ stream of the unsynced drives).
# Load with dynadepth_core.imu.load_imu_noise("config/imu_oxts_rt3003.yaml").
# All densities are continuous-time; a discrete sample at rate f has std density * sqrt(f).
#
# Why these are larger than the datasheet: the RT3003 datasheet gives an angle random walk of
# about 0.2 deg/sqrt(h) (= 5.8e-5 rad/s/sqrt(Hz)) and a gyro bias instability of about 2 deg/h for
# the raw sensors, but KITTI's oxts records are the INS's filtered, vehicle-frame outputs,
# quantised and time-stamped with jitter, and the car vibrates. The values below are the continuous
# variances the original DynaDepth implementation used on KITTI (gyro 1e-7, accel 1e-2, gyro bias
# 1e-7, accel bias 1e-3, per axis), written here as standard deviations (square roots) so the
# trained models and the EKF's gain behave like the paper's set-up. Tune them with the NEES/NIS
# statistics of `dynadepth eval` on your own drives.
imu_noise:
  # Gyroscope white noise [rad/s/sqrt(Hz)] = sqrt(1e-7).
  gyro_noise: 3.1623e-4
  # Accelerometer white noise [m/s^2/sqrt(Hz)] = sqrt(1e-2).
  accel_noise: 1.0e-1
  # Gyroscope bias random walk [rad/s^2/sqrt(Hz)] = sqrt(1e-7).
  gyro_bias_rw: 3.1623e-4
  # Accelerometer bias random walk [m/s^3/sqrt(Hz)] = sqrt(1e-3).
  accel_bias_rw: 3.1623e-2
