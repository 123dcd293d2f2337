# EstimatorConfig overrides for wheeled vehicles (cars, wheeled robots): the "no side slip, no
# vertical speed" constraint of base_link (needs base_link -> IMU, T_base_imu, from /tf_static or
# the node's T_base_imu parameter). Used with GNSS speed: the filter's velocity direction then no
# longer depends on the pose net, and while the filter initialises the published motion takes the
# vehicle's direction instead of the pose net's, so degraded images do not steer it.
# dynadepth eval --estimator-config config/estimator/wheeled_vehicle.yaml ...;
# benchmarks.eval_odometry --estimator-config ...; the node: -p estimator.nonholonomic_std:=0.1.
# 0.1 m/s chosen on validation seed 50 only (docs/EKF.md, "Wheeled-vehicle profile"): 0.03 made the
# vertical axis overconfident (0.32-0.37 of intervals within 1 sigma), 0.3 underconfident (0.83-0.90).
# Handheld rigs and drones violate it: leave it off there.
nonholonomic_std: 0.1
