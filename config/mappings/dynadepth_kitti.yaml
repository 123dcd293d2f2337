# Bags written by `dynadepth kitti2bag` (camera 02 as the training camera). Use: --topics dynadepth_kitti
description: "dynadepth kitti2bag: camera_02, 100 Hz extract OXTS IMU, OXTS ground-truth odometry"
topics:
  image: /camera_02/image_raw
  camera_info: /camera_02/camera_info
  imu: /imu/data
  tf_static: /tf_static
  gt_odom: /ground_truth/odom
  velodyne: /velodyne_points
frames:
  odom: odom
  base: base_link
  imu: imu_link
  camera: camera_02_optical_frame
imu_rate_hz: 100
