"""dynadepth_core.training."""
