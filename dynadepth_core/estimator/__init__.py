"""dynadepth_core.estimator."""
