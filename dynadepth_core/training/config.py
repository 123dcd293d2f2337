"""Typed training configuration loaded from commented YAML (``config/train_*.yaml``).

Every section is a dataclass; loading rejects unknown keys (naming the full key, e.g.
``optim.lerning_rate``) and values of the wrong type. The resolved config (defaults filled in,
command-line overrides applied) is written to the run directory and stored in every checkpoint
as a plain dict (:meth:`TrainConfig.to_dict`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dynadepth_core.files import read_yaml_mapping, write_text_atomic
from dynadepth_core.geometry.tracks import TRANSLATION_SOURCES
from dynadepth_core.nets.errors import NetError
from dynadepth_core.nets.model import PRESETS, ModelConfig, preset_config
from dynadepth_core.training.errors import TrainConfigError
from dynadepth_core.training.velocity import GNSS_VELOCITY, VELOCITY_SOURCES

POSE_TRANS_INIT = ("auto", "gnss", "none")
RENAMED_SOURCES = {"gt_odom": "oracle", "net": "gnss (with gnss_velocity: nets)"}
PRECISIONS = ("fp32", "bf16", "fp16")


@dataclass
class DataConfig:
    """Reading and augmenting the bags.

    time_offset_ns: camera-IMU clock offset ``t_imu = t_cam + offset`` [ns]; null = the rig's. max_imu_gap_s: an IMU gap
    above this inside a frame interval rejects the sample [s]. cache_in_memory: decode every sample
    once and keep it (fast epochs on small synthetic sets). color_jitter: brightness/contrast/
    saturation jitter of the network inputs (losses use the original images). flip_prob: horizontal
    flips; forced to 0 while IMU terms are on (DESIGN.md section 6, pitfall 3). imu_noise_file: YAML
    of IMU noise densities for the EKF (``config/imu_*.yaml``); null = ``ImuNoise()`` defaults.
    topics: topic mapping of bags from other tools (``config/mappings`` preset or YAML); null = detected.
    frame_stride: training triplets (k-s, k, k+s) of every s-th frame (``BagDataset``'s ``frame_stride``):
    more parallax per triplet for slow platforms (drones, handheld); the validation set keeps 1.
    occlusion_prob: probability per frame of flat-coloured rectangles pasted on the network inputs only
    (``training.data.occlude``; the losses see the original frames): robustness to occluders (moving
    objects, a wiper, dirt) in the depth's scale; 0 = off.
    """

    time_offset_ns: int | None = None
    max_imu_gap_s: float = 0.05
    cache_in_memory: bool = True
    num_workers: int = 0
    color_jitter: bool = True
    flip_prob: float = 0.5
    imu_noise_file: str | None = None
    topics: str | None = None
    frame_stride: int = 1
    occlusion_prob: float = 0.0


@dataclass
class LossConfig:
    """Weights of the paper's total loss (Sec. 4.1) and photometric settings.

    geometry_consistency: weight of ``L_gc`` (``losses.geometry_consistency``; Bian et al. 2019, not the
    paper's): the target's depth carried into each source view (with the fused / IMU motion) against the
    source's own predicted depth, so the net's depth level agrees from frame to frame (the tracks'
    translation takes each frame's level). 0 (default) = off: the sources' depth is not even computed;
    > 0 runs the depth net on the two source frames too (about +1 depth forward and backward each).
    occlusion_invariance: weight of an occluder-invariance term (not the paper's): the target frame once more
    through the depth net with 1-3 rectangles cut from *other* samples' frames pasted on it
    (``training.data.paste_patches``: real texture at a wrong place, not the evaluation's flat squares), and
    the mean ``|log D_occ - log D|`` outside the pasted rectangles against the clean frame's depth (no
    gradient through that one): what an occluder does to the depth elsewhere, the depth level the odometry's
    tracks take, is penalised directly. 0 (default) = off; > 0 costs one more depth forward and backward.
    """

    smoothness: float = 1e-3
    imu_photo: float = 0.5
    consistency: float = 0.01
    vg: float = 1e-3
    ssim_alpha: float = 0.85
    automask: bool = True
    geometry_consistency: float = 0.0
    occlusion_invariance: float = 0.0


@dataclass
class MethodConfig:
    """Ablation switches (paper Table 3) and where v, g come from. All IMU terms off = vision-only.

    velocity_source: ``gnss`` (GNSS speed, the paper), ``imu`` (visual-inertial alignment, no speed
    sensor) or ``oracle`` (ground-truth odometry: upper-bound rows only). gnss_velocity (``gnss``
    only): ``vehicle`` (speed along the vehicle's forward axis) or ``nets`` (the paper's M_v/M_g).
    nhc_frac, nhc_floor_mps: across-track velocity std of ``vehicle``, ``frac * speed + floor``.
    align_* (``imu`` only, :mod:`dynadepth_core.training.alignment_table`): window and stride
    [intervals], first refresh and refresh period [steps], the solver's condition threshold.
    pose_trans_init: the pose net's translation head at step 0: ``gnss`` (bias = the training bags'
    mean GNSS step along the vehicle's forward axis, ``BagDataset.mean_gnss_step_c``), ``none`` (zero, the
    original; default: the shipped model's), ``auto`` (``gnss`` when the IMU terms use the ``gnss``
    source, else ``none``).
    imu_accel: False = the "constant velocity" ablation, the accelerometer's motion part removed from
    the IMU warp and the EKF (:mod:`dynadepth_core.imu.constant_velocity`; results table only).
    align_reweight (``imu`` only): rounds of per-axis variance-component estimation of the pose net's
    translation noise in each window's alignment (``imu.alignment``, ``reweight``): the net's stated
    covariance is not calibrated in this mode (no sensor reference); as stated (~1.5x the residuals'
    variance) it left every window just below ``align_min_condition`` (0 of 84 on the drone drives;
    80 of 84 with 3 rounds). 0 = trust it.
    align_axis_gains (``imu`` only): at each refresh, estimate the pose net's scale per camera axis in
    every good window (``imu.alignment.align_axis_scales``), pool the ratios over all windows
    (``pool_axis_gains``) and correct the net's translations by them before the windows' alignment, so
    the velocity level along the track comes from the IMU's surge, not from the sideways weave's scale
    times the net's forward/sideways ratio (issue #18, docs/TRAINING.md).
    align_speed_sigma (``imu`` only): relative 1-sigma of the speed *level* the alignment hands the
    table: each frame's velocity covariance gets ``align_speed_sigma^2 v v^T`` (rank one, along the
    velocity). The IMU observes velocity changes, not a constant offset of the pose net's translation,
    which the solver's covariance cannot contain; 0 = the solver's covariance alone (docs/TRAINING.md).
    align_translation (``imu`` only): the translations the alignment fits: ``pose_net`` (the net's) or
    ``tracks`` (Lucas-Kanade tracks lifted with the depth net's depth and rotated by the gyro: geometric
    along the track, where the net's translation is nearly a constant; docs/TRAINING.md).
    align_gyro_fallback (``imu`` only): a sample no good alignment window covers (every sample before
    the first refresh) gets the IMU warp of the gyro's rotation with the pose net's translation instead
    of no IMU terms: the gyro is metric-free and exact over a frame, so the IMU and consistency terms
    teach the pose net rotation from the first step (on handheld motion the rotation dominates the
    image motion, and a pose net trained on vision alone had learned none of it in 600 steps).
    gyro_rotation: every warp (``L_photo`` too) uses the gyro's rotation over the interval, the pose
    net supplies only the translation (an experiment for handheld motion; its rotation head then
    gets no gradient, and the runtime filter relies on the gyro for rotation anyway).
    See :mod:`dynadepth_core.training.velocity`.
    """

    use_ekf: bool = True
    imu_photo: bool = True
    consistency: bool = True
    vg: bool = True
    velocity_source: str = "gnss"
    gnss_velocity: str = "vehicle"
    nhc_frac: float = 0.03
    nhc_floor_mps: float = 0.05
    align_window: int = 40
    align_stride: int = 10
    align_start: int = 200
    align_refresh_every: int = 250
    align_min_condition: float = 10.0
    align_reweight: int = 3
    align_axis_gains: bool = False
    align_speed_sigma: float = 0.0
    align_translation: str = "pose_net"
    pose_trans_init: str = "none"
    imu_accel: bool = True
    align_gyro_fallback: bool = False
    gyro_rotation: bool = False


@dataclass
class EkfSection:
    """Initial EKF variances per axis (see ``dynadepth_core.ekf.config``) and the filter dtype."""

    var_vel: float = 1e-4
    var_grav: float = 1e-8
    var_bias_gyro: float = 1e-12
    var_bias_accel: float = 1e-2
    dtype: str = "float32"


@dataclass
class OptimConfig:
    """Adam and the paper's schedule scaled to the step budget (lr x decay_factor after decay_at)."""

    lr: float = 1e-4
    batch_size: int = 8
    max_steps: int = 1000
    decay_at: float = 0.5
    decay_factor: float = 0.1
    weight_decay: float = 0.0
    grad_clip: float = 0.0


@dataclass
class RunConfig:
    """Run-time settings.

    precision: fp32, bf16 (CPU/CUDA autocast) or fp16 (CUDA AMP with a grad scaler).
    num_threads: torch intra-op threads per process (0 = leave torch's default).
    log_every / checkpoint_every / val_every: in steps (0 disables validation).
    val_max_samples: validation samples per run of the validation. max_nonfinite_in_a_row: stop after
    this many consecutive non-finite losses. compile_losses: the photometric error (with its hand-derived backward,
    ``losses.fast_photometric``) and the warps' geometry (``geometry.warp.inverse_warp(compiled=True)``) compiled by
    ``torch.compile``; needs a C++ compiler on the CPU (without one: eager, with a warning).
    keep_heap: tune glibc's allocator so that a step's activations are served from the heap instead of freshly
    faulted-in pages (``training.data.keep_heap_for_steps``; default on; no effect where the C library is not
    glibc).
    """

    seed: int = 0
    precision: str = "fp32"
    channels_last: bool = False
    num_threads: int = 0
    log_every: int = 10
    checkpoint_every: int = 200
    val_every: int = 200
    val_max_samples: int = 64
    max_nonfinite_in_a_row: int = 20
    compile_losses: bool = False
    keep_heap: bool = True
    imagenet_weights: str | None = None


@dataclass
class TrainConfig:
    """The whole training configuration."""

    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    method: MethodConfig = field(default_factory=MethodConfig)
    ekf: EkfSection = field(default_factory=EkfSection)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)

    @property
    def uses_imu(self) -> bool:
        """True if any IMU-based loss term is on."""
        return self.method.imu_photo or self.method.consistency

    def validate(self) -> None:
        """Cross-field checks; raises :class:`TrainConfigError` naming the key."""
        m = self.method
        if m.velocity_source in RENAMED_SOURCES:
            raise TrainConfigError(
                f"method.velocity_source {m.velocity_source!r} was renamed: use "
                f"{RENAMED_SOURCES[m.velocity_source]} (docs/TRAINING.md, 'Velocity and gravity')"
            )
        if m.velocity_source not in VELOCITY_SOURCES:
            raise TrainConfigError(
                f"method.velocity_source must be one of {VELOCITY_SOURCES}, got {m.velocity_source!r}"
            )
        if m.gnss_velocity not in GNSS_VELOCITY:
            raise TrainConfigError(f"method.gnss_velocity must be one of {GNSS_VELOCITY}, got {m.gnss_velocity!r}")
        if m.align_window < 3 or m.align_stride < 1 or m.align_refresh_every < 1 or m.align_start < 0 \
                or m.align_reweight < 0:
            raise TrainConfigError(
                "need method.align_window >= 3, align_stride >= 1, align_refresh_every >= 1, align_start >= 0, "
                "align_reweight >= 0"
            )
        if not 0.0 <= m.align_speed_sigma <= 2.0:
            raise TrainConfigError(f"method.align_speed_sigma must be a relative 1-sigma in [0, 2] (e.g. 0.2), "
                                   f"got {m.align_speed_sigma}")
        if m.align_translation not in TRANSLATION_SOURCES:
            raise TrainConfigError(
                f"method.align_translation must be one of {TRANSLATION_SOURCES}, got {m.align_translation!r}")
        if m.pose_trans_init not in POSE_TRANS_INIT:
            raise TrainConfigError(
                f"method.pose_trans_init must be one of {POSE_TRANS_INIT}, got {m.pose_trans_init!r}"
            )
        if m.nhc_frac < 0 or m.nhc_floor_mps <= 0:
            raise TrainConfigError("method.nhc_frac must be >= 0 and method.nhc_floor_mps > 0")
        if self.run.precision not in PRECISIONS:
            raise TrainConfigError(f"run.precision must be one of {PRECISIONS}, got {self.run.precision!r}")
        if self.ekf.dtype not in ("float32", "float64"):
            raise TrainConfigError(f"ekf.dtype must be 'float32' or 'float64', got {self.ekf.dtype!r}")
        needs_net = self.uses_imu and m.velocity_source == "gnss" and m.gnss_velocity == "nets"
        if needs_net and self.model.vg_net == "none":
            raise TrainConfigError(
                "method.gnss_velocity 'nets' needs model.vg_net 'shared' or 'separate' (it is 'none')"
            )
        o = self.optim
        if o.batch_size < 1 or o.max_steps < 1 or o.lr <= 0:
            raise TrainConfigError("optim.batch_size and optim.max_steps must be >= 1 and optim.lr > 0")
        if not 0.0 < o.decay_at <= 1.0 or not 0.0 < o.decay_factor <= 1.0:
            raise TrainConfigError("optim.decay_at and optim.decay_factor must be in (0, 1]")
        if isinstance(self.data.frame_stride, bool) or not isinstance(self.data.frame_stride, int) \
                or self.data.frame_stride < 1:
            raise TrainConfigError(f"data.frame_stride must be a whole number >= 1, got {self.data.frame_stride!r}")
        if not 0.0 <= self.data.flip_prob <= 1.0:
            raise TrainConfigError(f"data.flip_prob must be in [0, 1], got {self.data.flip_prob}")
        if not 0.0 <= self.data.occlusion_prob <= 1.0:
            raise TrainConfigError(f"data.occlusion_prob must be in [0, 1], got {self.data.occlusion_prob}")
        if not self.loss.occlusion_invariance >= 0:
            raise TrainConfigError(
                f"loss.occlusion_invariance must be >= 0 (0 = off), got {self.loss.occlusion_invariance}")
        if not self.loss.geometry_consistency >= 0:
            raise TrainConfigError(
                f"loss.geometry_consistency must be >= 0 (0 = off), got {self.loss.geometry_consistency}")
        if self.run.checkpoint_every < 1 or self.run.log_every < 1:
            raise TrainConfigError("run.checkpoint_every and run.log_every must be >= 1")
        try:
            self.model.validate()
        except NetError as err:
            raise TrainConfigError(f"model: {err}") from err

    def effective_flip_prob(self) -> float:
        """Flip probability actually used: 0 while IMU terms are on or the pose net takes gyro-derotated
        pairs (neither the IMU motion nor the gyro's rotation is mirrored)."""
        return 0.0 if self.uses_imu or self.model.pose_derotate else self.data.flip_prob

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (YAML/JSON/checkpoint safe)."""
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()
        return d


_SECTIONS: dict[str, type] = {
    "data": DataConfig,
    "loss": LossConfig,
    "method": MethodConfig,
    "ekf": EkfSection,
    "optim": OptimConfig,
    "run": RunConfig,
}


def _check_type(value: Any, annotation: Any, key: str) -> Any:
    """Coerce/validate a YAML value against a dataclass field annotation."""
    origin = typing.get_origin(annotation)
    if origin in (types.UnionType, typing.Union):
        args = typing.get_args(annotation)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _check_type(value, inner[0], key)
    if annotation is bool:
        if not isinstance(value, bool):
            raise TrainConfigError(f"config key '{key}' must be true or false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TrainConfigError(f"config key '{key}' must be an integer, got {value!r}")
        return value
    if annotation is float:
        if isinstance(value, str):
            try:
                value = float(value)  # YAML reads "1e-4" (no dot) as a string
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise TrainConfigError(f"config key '{key}' must be a finite number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise TrainConfigError(f"config key '{key}' must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise TrainConfigError(f"config key '{key}' must be a list, got {value!r}")
        elem = typing.get_args(annotation)[0]
        return tuple(_check_type(v, elem, f"{key}[{i}]") for i, v in enumerate(value))
    return value


def _section_from_dict(cls: type, data: Any, prefix: str) -> Any:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise TrainConfigError(f"config section '{prefix}' must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            raise TrainConfigError(f"unknown config key '{prefix}.{key}'; known keys of '{prefix}': {', '.join(names)}")
    kwargs = {k: _check_type(v, hints[k], f"{prefix}.{k}") for k, v in data.items()}
    return cls(**kwargs)


def _model_from_dict(data: Any) -> ModelConfig:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise TrainConfigError(f"config section 'model' must be a mapping, got {type(data).__name__}")
    data = dict(data)
    preset = data.pop("preset", None)
    hints = typing.get_type_hints(ModelConfig)
    names = [f.name for f in dataclasses.fields(ModelConfig)]
    for key in data:
        if key not in names:
            raise TrainConfigError(
                f"unknown config key 'model.{key}'; known keys of 'model': preset, {', '.join(names)}"
            )
    kwargs = {k: _check_type(v, hints[k], f"model.{k}") for k, v in data.items()}
    try:
        if preset is not None:
            if preset not in PRESETS:
                raise TrainConfigError(f"config key 'model.preset' must be one of {sorted(PRESETS)}, got {preset!r}")
            return preset_config(preset, **kwargs)
        cfg = ModelConfig(**kwargs)
        cfg.validate()
        return cfg
    except NetError as err:
        raise TrainConfigError(f"model: {err}") from err


def config_from_dict(data: dict[str, Any], source: str = "<dict>") -> TrainConfig:
    """Build a validated :class:`TrainConfig`; unknown keys raise :class:`TrainConfigError` naming them."""
    if not isinstance(data, dict):
        raise TrainConfigError(f"{source}: a training config must be a mapping of sections")
    known = ["model", *_SECTIONS]
    for key in data:
        if key not in known:
            raise TrainConfigError(f"{source}: unknown config key '{key}'; known sections: {', '.join(known)}")
    try:
        cfg = TrainConfig(
            model=_model_from_dict(data.get("model")),
            **{name: _section_from_dict(cls, data.get(name), name) for name, cls in _SECTIONS.items()},
        )
        cfg.validate()
    except TrainConfigError as err:
        raise TrainConfigError(f"{source}: {err}") from err
    return cfg


def load_config(path: str | Path) -> TrainConfig:
    """Read a YAML training config; errors name the file and the key."""
    path = Path(path)
    return config_from_dict(read_yaml_mapping(path, "training config", TrainConfigError), str(path))


def save_config(cfg: TrainConfig, path: str | Path) -> None:
    """Write the resolved config as YAML atomically (temp file + rename)."""
    write_text_atomic(
        path,
        "# resolved training config (defaults filled in, overrides applied)\n"
        + yaml.safe_dump(cfg.to_dict(), sort_keys=False),
    )
