"""dynadepth_core.imu."""
