"""dynadepth_core.ekf."""
