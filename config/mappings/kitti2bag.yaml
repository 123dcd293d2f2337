# ROS 1 bags made by the `kitti2bag` tool (tomas789/kitti2bag) from KITTI raw *synced* drives.
# rosbags reads the .bag directly (no conversion needed); `rosbags-convert --src X.bag --dst DIR`
# also turns it into a rosbag2 bag. Use: --topics kitti2bag
description: "kitti2bag (ROS 1): left colour camera, 10 Hz OXTS IMU, tf world->base_link as ground truth"
topics:
  image: /kitti/camera_color_left/image_raw          # sensor_msgs/Image (rgb8/bgr8)
  camera_info: /kitti/camera_color_left/camera_info  # K/P from P_rect_02
  imu: /kitti/oxts/imu                               # sensor_msgs/Imu at 10 Hz (synced OXTS)
  tf_static: /tf_static                              # base_link -> imu_link -> camera_color_left, velo_link
  gt_tf: /tf                                         # world -> base_link from OXTS (ground-truth pose)
  velodyne: /kitti/velo/pointcloud                   # sensor_msgs/PointCloud2 for ground-truth depth
frames:
  odom: world
  base: base_link
  imu: imu_link
  camera: camera_color_left
# The synced KITTI OXTS is 10 Hz: readers warn that the IMU terms are weak.
imu_rate_hz: 10
