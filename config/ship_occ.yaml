# EXPERIMENT (docs/TRAINING.md, "Occluder invariance"), not the shipped recipe: config/ship.yaml with
# loss.occlusion_invariance 0.1 in the DynaDepth run (config/train_cpu_occ.yaml) and no baseline. Run:
# python -m dynadepth_core.training.recipe --recipe config/ship_occ.yaml --out runs/ship_occ --models-dir runs/ship_occ/models --no-baseline
width: 320                 # [px] rendered = model input size (CPU preset)
height: 96
train:                     # seeds >= 100 and the 'heldout' world are evaluation-only (checked)
  - world: default         # the four street styles of the first shipped model (no-regression target); seeds 7-18
    seeds: {from: 1, to: 18} # since the 21st session: more streets steady the depth net's level (docs/RESULTS.md)
    frames: 250
  - world: randomized      # domain-randomized city: turns, shadows, varied cameras and mounts (docs/SYNTHETIC.md)
    seeds: {from: 1, to: 16}
    frames: 100
val:                       # model selection and the sensor-only covariance calibration
  - world: default
    seeds: [50]
    frames: 60
  - world: randomized
    seeds: [50]
    frames: 60
dynadepth_config: config/train_cpu_occ.yaml        # train_cpu.yaml + loss.occlusion_invariance 0.1
baseline_config: config/train_cpu_vision_only.yaml # no IMU term: up-to-scale depth
max_steps: 4000            # per run, batch 6 (2-core CPU: ~1.7 h for both runs at once)
parallel: true             # both runs at once, an equal share of the cores each (1 thread each on 2 cores)
render_workers: 1
model_name: dynadepth_occ
baseline_name: vision_only_occ
