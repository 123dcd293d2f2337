"""EuRoC / ASL dataset folders (``mav0/cam0``, ``imu0``, ...) -> rosbag2 bags (``dynadepth euroc2bag``)."""
