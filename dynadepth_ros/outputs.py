"""The node's output side: publishers of depth, its camera_info, previews, odometry and ego-motion.

Built from :class:`~dynadepth_core.estimator.types.EstimatorResult` (core arrays) with the rclpy
message builders of :mod:`dynadepth_ros.conversions`. The coloured depth and the point cloud are only
computed while someone subscribes. ``~/depth`` keeps **the input image's header** (stamp, frame id);
``~/depth/camera_info`` is always pinhole (the undistorted image's K for a distorted camera).
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Header

from dynadepth_core.estimator.types import EstimatorResult
from dynadepth_ros import conversions as conv
from dynadepth_ros.params import NodeParams

try:  # tf2 is not available as PyPI wheels (DESIGN.md section 7); with a full ROS install it is.
    from tf2_ros import TransformBroadcaster  # type: ignore[import-not-found, unused-ignore]
except ImportError:  # pragma: no cover - depends on the installation
    TransformBroadcaster = None


class NodeOutputs:
    """Every publisher of ``depth_node`` (relative names under the node: ``~/depth`` ...)."""

    def __init__(self, node: Node, params: NodeParams, qos: QoSProfile) -> None:
        self.depth = node.create_publisher(Image, "~/depth", qos)
        self.depth_info = node.create_publisher(CameraInfo, "~/depth/camera_info", qos)
        self.colored = node.create_publisher(Image, "~/depth/colored", qos) if params.publish_colored else None
        self.points = node.create_publisher(PointCloud2, "~/points", qos) if params.publish_points else None
        self.odom = node.create_publisher(Odometry, "~/odometry", qos)
        self.ego = node.create_publisher(PoseWithCovarianceStamped, "~/ego_motion", qos)
        self.tf: Any = None
        if params.publish_tf:
            if TransformBroadcaster is None:
                node.get_logger().info("tf2_ros is not importable (PyPI wheels): TF odom->base_link is not "
                                       "broadcast; use ~/odometry")
            else:  # pragma: no cover - needs a full ROS install
                self.tf = TransformBroadcaster(node)

    def publish(self, result: EstimatorResult, header: Header, params: NodeParams) -> None:
        """Publish one frame's result under the input image's ``header``."""
        depth = result.depth
        self.depth.publish(conv.depth_to_image(depth, header))
        self.depth_info.publish(conv.K_to_camera_info(result.K, depth.shape[1], depth.shape[0], header))
        if self.colored is not None and self.colored.get_subscription_count() > 0:
            self.colored.publish(conv.rgb_to_image(conv.colorize_depth(depth), header))
        if self.points is not None and self.points.get_subscription_count() > 0:
            self.points.publish(conv.depth_to_pointcloud(depth, result.K, header, params.points_stride))
        odom_header = Header(stamp=header.stamp, frame_id=params.odom_frame)
        self.odom.publish(conv.odometry_msg(result.T_odom_base, result.cov_pose, result.twist, result.cov_twist,
                                            odom_header, params.base_frame))
        if not result.flags.first_frame:
            self.ego.publish(conv.pose_with_covariance_msg(result.T_ck_ck1, result.cov_ck_ck1, header))
        if self.tf is not None:  # pragma: no cover - needs tf2_ros
            self._broadcast_tf(result, odom_header, params.base_frame)

    def _broadcast_tf(self, result: EstimatorResult, header: Header, child: str) -> None:  # pragma: no cover
        from geometry_msgs.msg import TransformStamped

        pose = conv.transform_to_pose(result.T_odom_base)
        tf = TransformStamped(header=header, child_frame_id=child)
        tf.transform.translation.x = pose.position.x
        tf.transform.translation.y = pose.position.y
        tf.transform.translation.z = pose.position.z
        tf.transform.rotation = pose.orientation
        self.tf.sendTransform(tf)
