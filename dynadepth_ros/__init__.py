"""dynadepth_ros: the thin rclpy layer (node, message conversions, bag player/recorder).

It converts ROS messages to plain arrays and dataclasses and delegates all work to
:mod:`dynadepth_core`.
"""
