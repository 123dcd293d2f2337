# Recipe of the IMU-only model (velocity_source: imu, no speed sensor) on drone (EuRoC MAV-like) motion, whose weave
# of tens of centimetres the pose net can see: python -m dynadepth_core.training.recipe --recipe config/ship_imu_drone.yaml --out runs/ship_imu_drone
width: 320
height: 96
train:
  - world: randomized
    seeds: {from: 1, to: 72}
    frames: 100
    extra: [--motion, drone]
val:                      # outside the training seeds (checked): until 2026-12-24 it was seed 50, a training drive
  - world: randomized
    seeds: [80]
    frames: 60
    extra: [--motion, drone]
dynadepth_config: config/train_cpu_imu_gyro.yaml  # the gyro rotation in every warp (a first run without it learned no rotation by step 400)
baseline_config: null
max_steps: 6000           # 5,975 s on a 2-core AVX-512 EPYC (2026-12-21; ~9.5 GB with 72 drives cached); the measured
                          # figures (docs/RESULTS.md, fourteenth session) are of 3,000 steps: 4,070 s on a 2-core Xeon
parallel: false
render_workers: 2
model_name: dynadepth_imu_drone
