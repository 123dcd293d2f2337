# EXPERIMENT (docs/RESULTS.md, "translation-head start"), not the shipped recipe: config/ship.yaml with the pose net's translation head
# starting at the mean GNSS step and 2200 steps. Run: python -m dynadepth_core.training.recipe --recipe config/ship_transinit.yaml --out runs/ship_transinit --models-dir runs/ship_transinit/models
# (its models are named dynadepth_transinit / vision_only_transinit; pass --models-dir to keep them out of the package).
width: 320                 # [px] rendered = model input size (CPU preset)
height: 96
train:                     # seeds >= 100 and the 'heldout' world are evaluation-only (checked)
  - world: default         # the four street styles of the first shipped model (no-regression target)
    seeds: {from: 1, to: 6}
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
dynadepth_config: config/train_cpu_transinit.yaml  # pose_trans_init gnss
baseline_config: config/train_cpu_vision_only.yaml # no IMU term: up-to-scale depth
max_steps: 2200            # per run, batch 6 (~92 min for both runs on 2 cores)
parallel: true             # both runs at once, one torch thread each (2 cores)
render_workers: 1
model_name: dynadepth_transinit
baseline_name: vision_only_transinit
