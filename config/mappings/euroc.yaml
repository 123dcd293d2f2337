# Bags written by `dynadepth euroc2bag` from EuRoC / ASL folders (cam0 as the depth camera).
# Detected automatically from the topics; explicit use: --topics euroc
description: "dynadepth euroc2bag: cam0 mono8 (radtan-distorted), 200 Hz imu0, Vicon/Leica ground-truth odometry"
topics:
  image: /cam0/image_raw            # sensor_msgs/Image mono8 752x480, distorted (D in camera_info)
  camera_info: /cam0/camera_info    # plumb_bob D from the radial-tangential calibration
  imu: /imu0                        # sensor_msgs/Imu at 200 Hz (ADIS16448)
  tf_static: /tf_static             # base_link -> imu_link, cam0_optical_frame, cam1_optical_frame
  gt_odom: /ground_truth/odom       # base_link in odom (state_groundtruth_estimate0), when present
frames:
  odom: odom
  base: base_link
  imu: imu_link
  camera: cam0_optical_frame
imu_rate_hz: 200
