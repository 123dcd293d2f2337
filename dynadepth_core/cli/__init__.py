"""dynadepth_core.cli."""
