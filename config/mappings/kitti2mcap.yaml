# Single-file MCAP made by the PyPI tool `kitti2mcap` from KITTI raw synced drives
# (pass the .mcap file itself as the bag). Use: --topics kitti2mcap
description: "kitti2mcap (ROS 2 MCAP file): left colour camera, 10 Hz OXTS IMU, tf map->base_link as ground truth"
topics:
  image: /kitti/camera_color_left/image_raw          # sensor_msgs/Image rgb8
  camera_info: /kitti/camera_color_left/camera_info
  imu: /kitti/imu                                    # sensor_msgs/Imu at 10 Hz (synced OXTS)
  tf_static: /tf_static                              # base_link -> camera_color_left, velodyne
  gt_tf: /tf                                         # map -> base_link
  velodyne: /kitti/velodyne_points
frames:
  odom: map
  base: base_link
  imu: base_link
  camera: camera_color_left
imu_rate_hz: 10
