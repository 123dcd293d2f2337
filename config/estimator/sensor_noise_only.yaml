# EstimatorConfig overrides: the runtime filter with the IMU's sensor noise alone, as before
# 2026-12-13 (dynadepth eval --estimator-config, dynadepth replay --config; the node:
# estimator.unmodelled_accel: 0.0). More accurate on some drives, but its fused covariance is 10-30x
# overconfident on the synthetic test drives (docs/EKF.md, "Consistency on the synthetic drives").
unmodelled_accel: 0.0
p0_vel_var: 0.01
