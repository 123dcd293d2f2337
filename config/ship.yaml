# The recipe of the shipped models: `make model` (= python -m dynadepth_core.training.recipe --recipe config/ship.yaml).
# Renders its own data, trains DynaDepth and the vision-only baseline side by side on the same bags, schedule and
# budget, calibrates the pose-net covariance from sensors (no ground truth), ships both. Every stage resumes.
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
level_val:                 # the depth level's sensor-only calibration (docs/TRAINING.md "The depth level from
  - world: default         # sensors"): the camera and image size the odometry runs with (the 640x192 evaluation
    seeds: [50, 51, 52, 53] # drives' rig; a net that is not focal-normalised has a level per camera and image
    frames: 60             # pipeline: on seed 50 rendered at 320x96 the shipped model read -0.45 %, at 640x192 +0.26 %)
    width: 640
    height: 192
dynadepth_config: config/train_cpu.yaml            # velocity_source gnss (GNSS speed + vehicle model)
baseline_config: config/train_cpu_vision_only.yaml # no IMU term: up-to-scale depth
max_steps: 4000            # per run, batch 6 (2-core CPU: ~1.7 h for both runs at once)
finetune:                  # then 800 DynaDepth steps with the occluder-invariance term from that run's weights
  config: config/train_cpu_finetune_occ.yaml  # (thirtieth session: the degraded-image odometry, docs/TRAINING.md)
  steps: 800
parallel: true             # both runs at once, an equal share of the cores each (1 thread each on 2 cores)
render_workers: 1
model_name: dynadepth_default
baseline_name: vision_only
