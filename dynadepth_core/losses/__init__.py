"""dynadepth_core.losses."""
