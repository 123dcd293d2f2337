# Parameters of dynadepth_ros/depth_node.
# Use: ros2 run dynadepth_ros depth_node --ros-args --params-file config/depth_node.yaml
depth_node:
  ros__parameters:
    # Model checkpoint (.pt); empty = the model shipped with the package.
    checkpoint: ""
    # Inference device: auto (cuda if available, else cpu), cpu, cuda.
    device: "auto"
    # REP 105 frames of the published odometry.
    odom_frame: "odom"
    base_frame: "base_link"
