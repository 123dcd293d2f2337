"""dynadepth_core.nets."""
