# IMU noise of the synthetic world (dynadepth synth): the values the simulator draws its samples
# with, so filters run on synthetic bags see exactly the noise they model.
# Load with dynadepth_core.imu.load_imu_noise("config/imu_synthetic.yaml").
# All densities are continuous-time; a discrete sample at rate f has std density * sqrt(f).
imu_noise:
  # Gyroscope white noise (angle random walk) [rad/s/sqrt(Hz)]. 1.7e-4 is a typical MEMS IMU
  # (ADIS16448-class, as in EuRoC); at 100 Hz this is 1.7e-3 rad/s per sample.
  gyro_noise: 1.7e-4
  # Accelerometer white noise (velocity random walk) [m/s^2/sqrt(Hz)]; 0.02 m/s^2 per sample at 100 Hz.
  accel_noise: 2.0e-3
  # Gyroscope bias random walk [rad/s^2/sqrt(Hz)]: the bias changes by this * sqrt(t) over t seconds.
  gyro_bias_rw: 2.0e-6
  # Accelerometer bias random walk [m/s^3/sqrt(Hz)].
  accel_bias_rw: 3.0e-4
