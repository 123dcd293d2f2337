"""The ``depth_node`` executable (placeholder until the node issue lands).

A real rclpy node that declares its parameters (read from ``--ros-args --params-file``), logs them,
spins, and exits 0 on SIGINT. ``main()`` only starts, spins and shuts down.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node


class DepthNode(Node):
    """Metric depth and fused odometry node (placeholder: parameters only)."""

    def __init__(self, context: Context | None = None) -> None:
        super().__init__("depth_node", context=context)
        self.declare_parameter("checkpoint", "")
        self.declare_parameter("device", "auto")
        self.declare_parameter("odom_frame", "odom")
        self.declare_parameter("base_frame", "base_link")
        names = ["checkpoint", "device", "odom_frame", "base_frame"]
        values = {n: self.get_parameter(n).value for n in names}
        self.get_logger().info(f"depth_node started with parameters {values}")


def main(args: list[str] | None = None) -> int:
    """Start, spin and shut down the node; 0 on SIGINT."""
    rclpy.init(args=args)
    node = DepthNode()
    executor = MultiThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
