"""dynadepth_core.evaluation."""
