"""dynadepth_core: everything of dynadepth_ros that is not ROS.

Networks, IMU preintegration, the camera-centric EKF, the DynaDepth losses, training from rosbag2
bags, evaluation, the synthetic camera+IMU world, the KITTI converter and the ``dynadepth`` CLI.
This package never imports rclpy or any ROS message module (a test enforces it); bags are read
and written with the pure-Python ``rosbags`` library.

See :mod:`dynadepth_core.conventions` for frames, units and clocks.
"""

__version__ = "0.1.0"
