"""The estimator facade (ROS-free): IMU + images in, metric depth and fused odometry out.

Used by the ROS node (``dynadepth_ros.depth_node``), ``dynadepth replay`` and ``dynadepth eval``::

    from dynadepth_core.estimator import Estimator, EstimatorConfig

    est = Estimator(EstimatorConfig(checkpoint=None, T_cb=T_cam_imu, time_offset_ns=0))
    est.feed_imu(stamp_ns, gyro, accel)                 # any thread, never blocks
    for result in est.feed_image(stamp_ns, rgb, K):     # runs the nets; [] while waiting for IMU
        publish(result.depth, result.T_odom_base, result.cov_pose, ...)
    est.poll()       # process frames that became ready (IMU arrived / timed out)
    est.flush()      # end of stream: process what is pending

See docs/ESTIMATOR.md for frames, covariance conventions, flags and the threading contract.
"""

from dynadepth_core.estimator.config import RANDOM_CHECKPOINT, EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorConfigError, EstimatorError, EstimatorInputError
from dynadepth_core.estimator.estimator import Estimator
from dynadepth_core.estimator.imu_buffer import ImuBuffer, ImuWindow, PushStatus
from dynadepth_core.estimator.inference import ModelRunner, cpu_has_fast_bf16, resolve_device, resolve_precision
from dynadepth_core.estimator.types import EstimatorFlags, EstimatorResult, EstimatorStats, cov_to_ros, vec_to_ros

__all__ = [
    "RANDOM_CHECKPOINT",
    "Estimator",
    "EstimatorConfig",
    "EstimatorConfigError",
    "EstimatorError",
    "EstimatorFlags",
    "EstimatorInputError",
    "EstimatorResult",
    "EstimatorStats",
    "ImuBuffer",
    "ImuWindow",
    "ModelRunner",
    "PushStatus",
    "cov_to_ros",
    "cpu_has_fast_bf16",
    "resolve_device",
    "resolve_precision",
    "vec_to_ros",
]
