# The shipped recipe's last stage (config/ship.yaml, finetune): train_cpu.yaml with the occluder-invariance term
# (loss.occlusion_invariance 0.1) for 800 steps after the 4,000 of train_cpu.yaml, from that run's weights, the
# learning rate 1e-4 again until 95 % of the 4,800 steps. Chosen in the thirtieth session (docs/TRAINING.md,
# "Occluder invariance as a last stage"). See docs/TRAINING.md.
# Every key is optional (defaults in dynadepth_core/training/config.py); unknown keys are errors.

model:
  preset: cpu             # cpu: ResNet-18 at width 0.5 (widths 32-256), 320x96 input; paper: R18, 640x192
  scales: [0]             # decoder scales with a loss (0 = full resolution); the paper uses [0, 1, 2, 3]
  min_depth: 0.1          # [m] disparity range of the sigmoid head
  max_depth: 100.0        # [m]
  init_depth: 10.0        # [m] first depth output everywhere (DESIGN.md 6b: 0.2 m collapsed)
  vg_net: shared          # velocity/gravity heads: shared (on the pose encoder), separate (paper), none
  rot_var_center: 1.0e-4  # [rad^2] pose-net rotation variance at zero output (bounds x 10^(+-range))
  trans_var_center: 1.0e-2  # [m^2] pose-net translation variance at zero output
  var_log10_range: 2.0    # variance bounds: center x 10^(+-range)
  pose_trans_gain: 10.0   # x the 0.01-scaled translation head (1 = original; metric translations are
                          # ~5.4x the original's virtual-baseline units, see nets/pose_net.py)

data:
  time_offset_ns: null    # camera-IMU clock offset t_imu = t_cam + offset [ns]; null = the rig's
  max_imu_gap_s: 0.05     # [s] an IMU gap longer than this rejects the frame interval
  cache_in_memory: true   # decode every sample once (uint8 in RAM)
  num_workers: 0          # unused with the cache
  color_jitter: true      # brightness/contrast/saturation jitter of the network inputs
  flip_prob: 0.5          # horizontal flips; forced to 0 while IMU terms are on (motion not mirrored)
  imu_noise_file: null    # IMU noise densities YAML for the EKF (config/imu_*.yaml); null = defaults
  topics: null            # topic mapping of foreign bags (config/mappings: kitti2bag, kitti2mcap, dynadepth_kitti) or YAML; null = detected
  occlusion_prob: 0.0     # per frame: flat-colour rectangles on the network inputs only (docs/TRAINING.md); 0 = off

loss:                     # paper Sec. 4.1: lambda_1..4 = 1e-3, 0.5, 0.01, 1e-3
  smoothness: 1.0e-3      # lambda_1, divided by 2^s at scale s
  imu_photo: 0.5          # lambda_2, L_photo^IMU
  consistency: 0.01       # lambda_3, L_photo^cons
  vg: 1.0e-3              # lambda_4, L_vg
  ssim_alpha: 0.85        # SSIM vs L1 mix of the photometric error
  automask: true          # monodepth2 auto-masking
  geometry_consistency: 0.0  # L_gc: the depth level held from frame to frame (Bian et al. 2019; docs/TRAINING.md); 0 = off
  occlusion_invariance: 0.1  # the depth elsewhere unchanged by pasted occluders (docs/TRAINING.md); 0 = off

method:                   # ablation switches (paper Table 3); all IMU terms off = vision-only baseline
  use_ekf: true           # fuse IMU and pose net in the camera-centric EKF for the IMU losses
  imu_photo: true         # L_photo^IMU
  consistency: true       # L_photo^cons
  vg: true                # L_vg (only trains the v/g nets, i.e. when a source below is 'net')
  velocity_source: gnss   # gnss (GNSS speed: the paper), imu (visual-inertial alignment, no speed sensor),
                          # oracle (ground-truth odometry: upper-bound rows only, never shipped)
  gnss_velocity: vehicle  # gnss only: vehicle (speed along base_link x, a car's no-side-slip model)
                          # or nets (the paper's M_v/M_g, |v| tied to the GNSS speed by L_vg)
  nhc_frac: 0.03          # vehicle: across-track velocity std = nhc_frac * speed + nhc_floor_mps [m/s]
  nhc_floor_mps: 0.05

ekf:                      # initial EKF variances per axis (original implementation's constants)
  var_vel: 1.0e-4         # [(m/s)^2] prior of v_ck for gnss_velocity: nets and oracle (vehicle: from the GNSS
                          # message's variance and the no-side-slip model, see training/velocity.py)
  var_grav: 1.0e-8        # [(m/s^2)^2] prior of g_ck for nets and oracle (vehicle: from the speed noise)
  var_bias_gyro: 1.0e-12  # [(rad/s)^2]
  var_bias_accel: 1.0e-2  # [(m/s^2)^2]
  dtype: float32          # filter dtype during training (float64 for checks)

optim:
  lr: 1.0e-4              # Adam learning rate (paper)
  batch_size: 6           # samples per step and process
  max_steps: 4800         # step budget (--max-steps overrides): the recipe's 4,000 + 800
  decay_at: 0.95          # lr x decay_factor from this fraction of max_steps: 1e-4 until step 4,560 of 4,800
  decay_factor: 0.1       # paper: 1e-4 -> 1e-5
  weight_decay: 0.0
  grad_clip: 0.0          # 0 = no clipping

run:
  seed: 0                 # initialisation, data order and augmentation
  precision: fp32         # fp32; bf16 (autocast) only pays on CPUs with AMX/AVX512-BF16 or CUDA (else 8-14x slower)
  channels_last: true     # NHWC convolutions (faster with bf16 on CPU)
  num_threads: 0          # torch threads per process (0 = torch default: all cores); the recipe gives
                          # runs trained side by side an equal share (docs/PERFORMANCE.md)
  compile_losses: true    # torch.compile the photometric error and the warps' geometry (~45 s compile)
  log_every: 10           # CSV/TensorBoard row every N steps
  checkpoint_every: 100   # checkpoints/last.pt every N steps (atomic) and at the end
  val_every: 200          # validation on --val-bag every N steps (0 = off)
  val_max_samples: 48     # validation samples
  max_nonfinite_in_a_row: 20  # stop after this many consecutive NaN/inf losses
  imagenet_weights: null  # local torchvision ResNet state dict (width-1 encoders only)
