"""``ros2 launch dynadepth_ros depth_node.launch.py``: depth_node with a params file, remappings, sim time, RViz.

Arguments (``name:=value``)::

    params_file   node parameters (default: the installed config/depth_node.yaml)
    image         input image topic            (default /camera/image_raw)
    camera_info   input CameraInfo topic       (default /camera/camera_info)
    imu           input IMU topic              (default /imu/data)
    use_sim_time  true when replaying a bag with /clock (bag_player, ros2 bag play --clock)
    rviz          true: also start RViz with the installed config/dynadepth.rviz

Example (a bag from ``dynadepth euroc2bag``)::

    ros2 launch dynadepth_ros depth_node.launch.py image:=/cam0/image_raw camera_info:=/cam0/camera_info \\
        imu:=/imu0 use_sim_time:=true rviz:=true
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "dynadepth_ros"


def generate_launch_description() -> LaunchDescription:
    """The launch description: the arguments above, depth_node, and RViz when ``rviz:=true``."""
    share = get_package_share_directory(PACKAGE)
    args = [
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, "config", "depth_node.yaml"),
                              description="depth_node parameters YAML (config/depth_node.yaml documents each key)"),
        DeclareLaunchArgument("image", default_value="/camera/image_raw", description="input sensor_msgs/Image"),
        DeclareLaunchArgument("camera_info", default_value="/camera/camera_info",
                              description="input sensor_msgs/CameraInfo (distorted cameras are undistorted)"),
        DeclareLaunchArgument("imu", default_value="/imu/data", description="input sensor_msgs/Imu"),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="use /clock (bag replay)"),
        DeclareLaunchArgument("rviz", default_value="false", description="also start RViz"),
    ]
    use_sim_time = LaunchConfiguration("use_sim_time")
    node = Node(
        package=PACKAGE,
        executable="depth_node",
        name="depth_node",
        output="screen",
        parameters=[LaunchConfiguration("params_file"), {"use_sim_time": use_sim_time}],
        remappings=[
            ("image", LaunchConfiguration("image")),
            ("camera_info", LaunchConfiguration("camera_info")),
            ("imu", LaunchConfiguration("imu")),
        ],
    )
    rviz = Node(
        package="rviz2",
        executable="rviz2",
        name="rviz2",
        arguments=["-d", os.path.join(share, "config", "dynadepth.rviz")],
        parameters=[{"use_sim_time": use_sim_time}],
        condition=IfCondition(LaunchConfiguration("rviz")),
    )
    return LaunchDescription([*args, node, rviz])
