# Experiment (third session): the imu recipe with the handheld drives rendered at a 3.33 Hz camera, so a training
# triplet spans ~0.3-0.45 m instead of ~0.1 m (parallax for the depth net; docs/RESULTS.md): python -m
# dynadepth_core.training.recipe --recipe config/ship_imu_lowrate.yaml --out runs/ship_imu_lowrate
width: 320
height: 96
train:
  - world: randomized
    seeds: {from: 1, to: 12}
    frames: 100
    extra: [--motion, handheld, --camera-rate, "3.333"]
val:
  - world: randomized
    seeds: [50]
    frames: 60
    extra: [--motion, handheld, --camera-rate, "3.333"]
dynadepth_config: config/train_cpu_imu.yaml
baseline_config: null
max_steps: 1200
parallel: false
render_workers: 1
model_name: dynadepth_imu_handheld_lowrate
