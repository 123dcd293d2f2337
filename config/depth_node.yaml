# Parameters of dynadepth_ros/depth_node. Every key is declared, with this description and its range,
# by dynadepth_ros/params.py (`ros2 param describe /depth_node <name>` shows the same text).
# Use: ros2 run dynadepth_ros depth_node --ros-args --params-file config/depth_node.yaml
#      (wheel installs: .venv/bin/depth_node --ros-args --params-file config/depth_node.yaml)
# Topics (remap with -r): subscribes image (or image/compressed), camera_info, imu, gnss/velocity (optional);
# publishes ~/depth, ~/depth/camera_info, ~/depth/colored, ~/points, ~/odometry, ~/ego_motion, /diagnostics. See docs/NODE.md.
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
      unmodelled_accel: 0.3
      # visual-inertial alignment window [s] that starts the filter (the pose net alone until then); range 0.1..60;
      #   dynamic
      align_window_s: 2.0
      # an ill-conditioned alignment grows its window up to this [s], then slides; range 0.1..600; dynamic
      align_max_window_s: 3.0
      # scale of the pose net's translations in the alignment (1.0: metric nets); 0 = estimate it (needs excitation:
      #   handheld/drone motion); range 0..100; dynamic
      align_fix_scale: 1.0
      # conditioning the alignment needs (1/condition ~ worst 1-sigma of gravity direction [rad]); range 0..1e+06;
      #   dynamic
      align_min_condition: 10.0
      # while the alignment window fills, publish the newest translation from a solve of the window so far (the
      #   visual translations smoothed through the IMU) once it holds this many intervals; 0 = off (the visual
      #   translation); range 0..1000; dynamic
      align_smooth_min_intervals: 0
      # chi^2 (6 dof) gate on a pose-net update's NIS (22.46 = 99.9 %); 0 = never gate; range 0..1e+06; dynamic
      nis_gate: 0.0
      # relative 1-sigma of the pose net's translation scale error (consider term Gamma_t + s^2 p p^T); range 0..0.99;
      #   dynamic
      pose_scale_std: 0.2
      # six factors on the diagonal of the pose net's covariance [rx, ry, rz, tx, ty, tz] (camera axes) as the filter
      #   uses it: a correction on top of the model's own calibration (default ones); dynamic
      pose_var_scale: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
      # match the pose net's measurement covariance per axis to its residuals against the IMU prediction, online (an
      #   upper bound on its error on this rig); dynamic
      pose_noise_adapt: true
      # running-mean length [frames] of that adaptation; range 1..1e+06; dynamic
      pose_noise_window: 10.0
      # residuals the adaptation needs before it changes the covariance; range 1..100000; dynamic
      pose_noise_warmup: 10
      # residuals after each filter start the adaptation does not use (they hold the start's error); range
      #   0..100000; dynamic
      pose_noise_settle: 2
      # use GNSS velocity messages on gnss/velocity (geometry_msgs/TwistWithCovarianceStamped) as speed updates |v| of
      #   the filter; without messages nothing changes; dynamic
      use_gnss: true
      # also use the GNSS's vertical speed (along the filter's gravity: frame-free too); dynamic
      gnss_vertical: true
      # nis_gate of the filter while GNSS speed arrives (chi^2 6 dof); 0 = never gate; -1 = same as
      #   estimator.nis_gate; range -1..1e+06; dynamic
      gnss_nis_gate: 22.46
      # GNSS receiver clock offset [s]: t_gnss = t_camera + offset; range -10..10; dynamic
      gnss_time_offset_s: 0.0
      # no GNSS speed update below this speed [m/s] (|v| is biased near 0); range 0..100; dynamic
      gnss_min_speed_m_s: 1.0
      # chi^2 (1 dof) gate on a GNSS speed update's NIS (10.83 = 99.9 %); 0 = never gate; range 0..1e+06; dynamic
      gnss_gate: 10.83
      # lower bound [(m/s)^2] of the speed variance from the message covariance (also for 'unknown'); range
      #   1e-12..100; dynamic
      gnss_var_floor: 0.0001
      # unmodelled_accel [m/s^2/sqrt(Hz)] of the filter while GNSS speed arrives; -1 = same as
      #   estimator.unmodelled_accel; range -1..100; dynamic
      gnss_unmodelled_accel: 0.5
      # pose_scale_std of the filter while GNSS speed arrives; -1 = same as estimator.pose_scale_std; range -1..0.99;
      #   dynamic
      gnss_pose_scale_std: -1.0
      # re-solve the alignment's gravity/velocity with the GNSS speeds of its window; dynamic
      gnss_refine_alignment: true
      # [m/s] wheeled vehicles only: 'no side slip, no vertical speed' of base_link as a pseudo-measurement of the
      #   filter, with GNSS and without (the vertical axis: estimator.nonholonomic_vertical_std); 0 = off (handheld
      #   rigs and drones violate it); range 0..100; dynamic
      nonholonomic_std: 0.0
      # [m/s] with nonholonomic_std: 1-sigma of the constraint's vertical axis (config/estimator/wheeled_vehicle.yaml:
      #   0.08); -1 = same as estimator.nonholonomic_std; range -1..100; dynamic
      nonholonomic_vertical_std: -1.0
      # [m/s] the same for the GNSS-aided filter (config/estimator/wheeled_vehicle.yaml: 0.04); -1 = same as
      #   estimator.nonholonomic_vertical_std; range -1..100; dynamic
      gnss_nonholonomic_vertical_std: -1.0
      # [rad] with nonholonomic_std: 1-sigma of the unobserved yaw between base_link's x axis and the direction of
      #   travel (a real car's ~0.0087); the published covariances consider it; 0 = off; range 0..0.5; dynamic
      nonholonomic_yaw_std: 0.0
      # with nonholonomic_std and visual_translation tracks: learn that yaw online from the tracks' direction of
      #   travel (nonholonomic_yaw_std its prior); the constraint turns by the estimate and the covariances consider
      #   its remaining 1-sigma; dynamic
      nonholonomic_yaw_estimate: false
      # [rad/sqrt(s)] random walk of the learned yaw (slip that varies over seconds); range 0..1; dynamic
      nonholonomic_yaw_walk: 0.0
      # translation of the visual measurement: tracks (Lucas-Kanade tracks lifted with the predicted depth, the
      #   gyro's rotation; the pose net's where they fail; ~9 ms per frame), or pose_net; one of: pose_net, tracks;
      #   dynamic
      visual_translation: tracks
      # with visual_translation tracks: the tracks' translation error the filter is told, relative 1-sigmas of the
      #   step [along, sideways, vertical] (white-noise equivalents; measure a rig's with python -m
      #   benchmarks.tracks_noise); dynamic
      tracks_rel_sigma: [0.056, 0.029, 0.007]
      # the depth net's scale on this drive measured at run time and applied to the published depth: imu
      #   (free-scale visual-inertial alignment of the tracks' translations), gnss (GNSS distance over the tracks'
      #   translations), off, or auto (= imu for a model trained with velocity_source imu); one of: auto, gnss,
      #   imu, off; dynamic
      online_scale: "auto"
      # [s] span of one online_scale alignment window; range 0.5..30; dynamic
      online_scale_window_s: 2.0
      # [frames] intervals between two online_scale window solves; range 1..1000; dynamic
      online_scale_every: 10
      # excitation (alignment condition) an online_scale imu window needs; car motion stays below ~15; range
      #   0..1e+06; dynamic
      online_scale_min_condition: 20.0
      # relative 1-sigma at which the online scale is applied; range 0.001..1; dynamic
      online_scale_apply_std: 0.05
      # largest relative 1-sigma of an online_scale window that is used (weakly excited ones are not); range
      #   0.001..1; dynamic
      online_scale_max_window_std: 0.08
      # [1/sqrt(s)] random walk of the online log-scale between windows; range 0..1; dynamic
      online_scale_walk: 0.05
      # relative 1-sigma of the correlated (scale-like) odometry translation error without GNSS: the published pose
      #   covariance adds s^2 p p^T so it grows with the distance like the drift; 0 = off; range 0..1; dynamic
      odom_scale_std: 0.03
      # odom_scale_std while GNSS speed arrives; range 0..1; dynamic
      gnss_odom_scale_std: 0.005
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
    # run the networks on a frame while it waits for its IMU coverage (the filter then runs when the IMU
    #   arrives; results unchanged); read only
    nets_ahead: true
    # the executor takes IMU messages at most this often [s], all queued ones at once: fewer wake-ups of the
    #   executor thread (0.22-0.29 -> 0.12-0.13 of a core at 200 Hz) for up to this much later IMU coverage; 0 = one
    #   wake-up per message; range 0..0.1; read only
    imu_batch_s: 0.02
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
      # qos.gnss.*: see the keys below
      gnss:
        # QoS reliability of the gnss subscription; one of: best_effort, reliable; read only
        reliability: "best_effort"
        # QoS history depth (keep last) [messages]; range 1..100000; read only
        depth: 10
      # qos.outputs.*: see the keys below
      outputs:
        # QoS reliability of the published topics; one of: best_effort, reliable; read only
        reliability: "reliable"
        # QoS history depth (keep last) [messages]; range 1..100000; read only
        depth: 10
