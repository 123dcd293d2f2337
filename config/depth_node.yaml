# Parameters of dynadepth_ros/depth_node. Every key is declared, with this description and its range,
# by dynadepth_ros/params.py (`ros2 param describe /depth_node <name>` shows the same text).
# Use: ros2 run dynadepth_ros depth_node --ros-args --params-file config/depth_node.yaml
#      (wheel installs: .venv/bin/depth_node --ros-args --params-file config/depth_node.yaml)
# Topics (remap with -r): subscribes image (or image/compressed), camera_info, imu; publishes ~/depth,
# ~/depth/camera_info, ~/depth/colored, ~/points, ~/odometry, ~/ego_motion, /diagnostics. See docs/NODE.md.
# 'dynamic' keys can be changed at run time (ros2 param set): the estimator is rebuilt before the next
# frame; 'read only' keys need a restart. Lengths m, times s, angles rad.
depth_node:
  ros__parameters:
    # Use the /clock topic (bag_player publishes it) instead of the wall clock; read only
    use_sim_time: false
    # model checkpoint (.pt); empty = the model shipped with the package; 'random' = an untrained model
    #   (tests, benchmarks); dynamic
    checkpoint: ""
    # inference device (auto = cuda if available); one of: auto, cpu, cuda; dynamic
    device: "auto"
    # inference precision: auto = bf16 on CPUs with AMX/AVX-512 bf16, fp16 on CUDA, else fp32; one of: auto,
    #   fp32, bf16, fp16; dynamic
    precision: "auto"
    # inference backend: auto = on CPU jit for bf16, onnxruntime for fp32; eager on CUDA; compile =
    #   torch.compile, jit = TorchScript freeze (bf16 weights with precision bf16), onnxruntime = ONNX Runtime
    #   fp32 on CPU; one of: auto, eager, compile, jit, onnxruntime; dynamic
    backend: "auto"
    # torch intra-op threads of the networks; 0 = auto: one core less than the machine has (at least 1),
    #   which leaves a core to DDS, the IMU and the camera driver; range 0..256; dynamic
    threads: 0
    # network input width [px], a multiple of 32; 0 = the checkpoint's; range 0..4096 step 32; dynamic
    input_width: 0
    # network input height [px], a multiple of 32; 0 = the checkpoint's; range 0..4096 step 32; dynamic
    input_height: 0
    # resolution of ~/depth: input = the input image's (pixel aligned with it), model = the network's; one of:
    #   input, model; dynamic
    output_resolution: "input"
    # depths beyond this [m] are published as NaN; 0 = keep all; range 0..1000; dynamic
    max_depth_m: 0.0
    # extrinsics T_cam_imu (maps IMU-frame points into the camera optical frame): 16 values row-major, or 7
    #   values [x, y, z, qx, qy, qz, qw] (m); [0.0] = identity; dynamic
    T_cam_imu: [0.0]
    # pose of the IMU in base_link (maps IMU-frame points into base_link): 16 values or [x y z qx qy qz qw];
    #   [0.0] = identity (the IMU frame is base_link); dynamic
    T_base_imu: [0.0]
    # camera-IMU clock offset [s]: t_imu = t_camera + offset; range -1..1; dynamic
    time_offset_s: 0.0
    # noise.*: see the keys below
    noise:
      # gyro white-noise density [rad/s/sqrt(Hz)]; range 0..1; dynamic
      gyro_noise: 0.00017
      # accelerometer white-noise density [m/s^2/sqrt(Hz)]; range 0..10; dynamic
      accel_noise: 0.002
      # gyro bias random walk [rad/s^2/sqrt(Hz)]; range 0..1; dynamic
      gyro_bias_rw: 2.0e-06
      # accelerometer bias random walk [m/s^3/sqrt(Hz)]; range 0..10; dynamic
      accel_bias_rw: 0.0003
    # estimator.*: see the keys below
    estimator:
      # IMU ring-buffer capacity [samples]; range 16..1000000; dynamic
      imu_buffer_len: 4096
      # frames waiting for IMU coverage inside the estimator; beyond it the oldest is dropped; range 1..64;
      #   dynamic
      max_pending_frames: 4
      # a frame waits at most this long [s, stream time] for IMU, then runs vision-only; range 0.001..10;
      #   dynamic
      frame_wait_timeout_s: 0.1
      # newest IMU older than this [s] before the frame: vision-only at once (no wait); range 0.001..60;
      #   dynamic
      imu_absent_s: 0.5
      # an IMU gap longer than this [s] inside a frame interval: that pair is vision-only; range 0.0001..10;
      #   dynamic
      max_imu_gap_s: 0.05
      # a stamp older than the newest by more than this [s] is a time jump (filter reset); range 0.001..3600;
      #   dynamic
      backwards_jump_s: 0.5
      # frames further apart than this [s] reset the filter; range 0.001..3600; dynamic
      long_gap_s: 1.0
      # filter initialisation of velocity/gravity: alignment (visual-inertial, first ~1 s), nets (v/g heads
      #   trained from sensors), or static (rig starts at rest); one of: alignment, nets, static; dynamic
      vg_init: "alignment"
      # start odom gravity-aligned (z up, yaw 0) instead of at the first base_link pose; dynamic
      gravity_align_odom: true
      # [m/s^2/sqrt(Hz)] added in quadrature to noise.accel_noise in the filter: the correlated velocity errors a
      #   white-noise IMU model leaves out (keeps the fused covariance honest); 0 = off; range 0..100; dynamic
      unmodelled_accel: 1.0
      # run the pose net in a second thread beside the depth net: auto = on for the CPU when it has at least
      #   twice the torch threads in cores; one of: auto, parallel, serial; dynamic
      parallel_nets: "auto"
      # model preset of checkpoint 'random' (cpu or paper); dynamic
      random_preset: "cpu"
      # seed of checkpoint 'random'; range 0..2147483647; dynamic
      seed: 0
    # REP 105 odometry frame (header of ~/odometry and ~/ego_motion's parent); read only
    odom_frame: "odom"
    # REP 105 robot frame (child of ~/odometry); the IMU frame of the rig; read only
    base_frame: "base_link"
    # subscribe sensor_msgs/CompressedImage on image/compressed instead of image; read only
    compressed: false
    # publish.*: see the keys below
    publish:
      # publish ~/depth/colored (rgb8 preview; computed only while subscribed); read only
      colored: true
      # publish ~/points (sensor_msgs/PointCloud2 from the depth); read only
      points: false
      # use every n-th pixel (both directions) for ~/points; range 1..64; read only
      points_stride: 2
      # broadcast TF odom -> base_link (only where tf2_ros is importable); read only
      tf: true
    # images waiting for inference: 1 = only the newest (stale frames dropped, lowest latency); more = bursts
    #   processed in order, oldest dropped beyond it (bag tests, offline-like use); range 1..1000; read only
    frame_queue: 1
    # period of /diagnostics [s]; range 0.1..60; read only
    diagnostics_period_s: 1.0
    # qos.*: see the keys below
    qos:
      # qos.image.*: see the keys below
      image:
        # QoS reliability of the image subscription; one of: best_effort, reliable; read only
        reliability: "best_effort"
        # QoS history depth (keep last) [messages]; range 1..100000; read only
        depth: 5
      # qos.camera_info.*: see the keys below
      camera_info:
        # QoS reliability of the camera_info subscription; one of: best_effort, reliable; read only
        reliability: "best_effort"
        # QoS history depth (keep last) [messages]; range 1..100000; read only
        depth: 5
      # qos.imu.*: see the keys below
      imu:
        # QoS reliability of the imu subscription; one of: best_effort, reliable; read only
        reliability: "best_effort"
        # QoS history depth (keep last) [messages]; range 1..100000; read only
        depth: 1000
      # qos.outputs.*: see the keys below
      outputs:
        # QoS reliability of the published topics; one of: best_effort, reliable; read only
        reliability: "reliable"
        # QoS history depth (keep last) [messages]; range 1..100000; read only
        depth: 10
