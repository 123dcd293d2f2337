# Recipe of the IMU-only model (velocity_source: imu, no speed sensor) on handheld/drone-like motion, where the
# scale is observable: python -m dynadepth_core.training.recipe --recipe config/ship_imu.yaml --out runs/ship_imu
width: 320
height: 96
train:
  - world: randomized
    seeds: {from: 1, to: 12}
    frames: 100
    extra: [--motion, handheld]
val:
  - world: randomized
    seeds: [50]
    frames: 60
    extra: [--motion, handheld]
dynadepth_config: config/train_cpu_imu.yaml
baseline_config: null
max_steps: 1200
parallel: false
render_workers: 1
model_name: dynadepth_imu_handheld
