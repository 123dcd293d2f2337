"""dynadepth_core.data."""
