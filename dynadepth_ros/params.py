"""Parameters of ``depth_node``: declared with descriptions and ranges, read into a typed record.

Every parameter is listed once in :data:`PARAMETERS` (name, default, description, range/choices,
whether it can change at run time). ``config/depth_node.yaml`` documents each key; a test checks
that the YAML and this table agree. Nested YAML keys map to dotted names (``qos.image.depth``).

Run-time changes: the model parameters (checkpoint, device, precision, input size, output
resolution) and the estimator parameters (extrinsics, time offset, noise) rebuild the estimator on
the next frame; topics, QoS and frames are read only (restart the node to change them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from dynadepth_core.errors import DynaDepthError
from dynadepth_core.estimator.config import (
    BACKENDS,
    DEVICES,
    ONLINE_SCALES,
    PARALLEL_NETS,
    PRECISIONS,
    RANDOM_CHECKPOINT,
    VG_INITS,
    VISUAL_TRANSLATIONS,
    EstimatorConfig,
)
from dynadepth_core.geometry.so3_np import quat_to_matrix
from dynadepth_core.imu.types import ImuNoise
from dynadepth_ros.errors import ParameterError


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter: default, description, optional range or choices, run-time changeable."""

    name: str
    default: Any
    description: str
    int_range: tuple[int, int, int] | None = None  # (from, to, step)
    float_range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    dynamic: bool = False


_QOS_TOPICS = ("image", "camera_info", "imu", "gnss", "outputs")

_EST = EstimatorConfig()
_NOISE = ImuNoise()

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "checkpoint", "",
        "model checkpoint (.pt); empty = the model shipped with the package; 'random' = an untrained model "
        "(tests, benchmarks)",
        dynamic=True,
    ),
    ParamSpec("device", "auto", "inference device (auto = cuda if available)", choices=DEVICES, dynamic=True),
    ParamSpec(
        "precision", "auto", "inference precision: auto = bf16 on CPUs with AMX/AVX-512 bf16, fp16 on CUDA, else fp32",
        choices=PRECISIONS, dynamic=True,
    ),
    ParamSpec("backend", "auto", "inference backend: auto = on CPU jit for bf16, onnxruntime for fp32; eager on CUDA; "
              "compile = torch.compile, jit = TorchScript freeze (bf16 weights with precision bf16), onnxruntime = "
              "ONNX Runtime fp32 on CPU",
              choices=BACKENDS, dynamic=True),
    ParamSpec("threads", 0, "torch intra-op threads of the networks; 0 = auto: one core less than the machine has "
              "(at least 1), which leaves a core to DDS, the IMU and the camera driver",
              int_range=(0, 256, 1), dynamic=True),
    ParamSpec("input_width", 0, "network input width [px], a multiple of 32; 0 = the checkpoint's",
              int_range=(0, 4096, 32), dynamic=True),
    ParamSpec("input_height", 0, "network input height [px], a multiple of 32; 0 = the checkpoint's",
              int_range=(0, 4096, 32), dynamic=True),
    ParamSpec(
        "output_resolution", "input",
        "resolution of ~/depth: input = the input image's (pixel aligned with it), model = the network's",
        choices=("input", "model"), dynamic=True,
    ),
    ParamSpec("max_depth_m", 0.0, "depths beyond this [m] are published as NaN; 0 = keep all",
              float_range=(0.0, 1000.0), dynamic=True),
    ParamSpec(
        "T_cam_imu", [0.0],
        "extrinsics T_cam_imu (maps IMU-frame points into the camera optical frame): 16 values row-major, "
        "or 7 values [x, y, z, qx, qy, qz, qw] (m); [0.0] = identity",
        dynamic=True,
    ),
    ParamSpec(
        "T_base_imu", [0.0],
        "pose of the IMU in base_link (maps IMU-frame points into base_link): 16 values or [x y z qx qy qz qw]; "
        "[0.0] = identity (the IMU frame is base_link)",
        dynamic=True,
    ),
    ParamSpec("time_offset_s", 0.0, "camera-IMU clock offset [s]: t_imu = t_camera + offset",
              float_range=(-1.0, 1.0), dynamic=True),
    ParamSpec("noise.gyro_noise", _NOISE.gyro_noise, "gyro white-noise density [rad/s/sqrt(Hz)]",
              float_range=(0.0, 1.0), dynamic=True),
    ParamSpec("noise.accel_noise", _NOISE.accel_noise, "accelerometer white-noise density [m/s^2/sqrt(Hz)]",
              float_range=(0.0, 10.0), dynamic=True),
    ParamSpec("noise.gyro_bias_rw", _NOISE.gyro_bias_rw, "gyro bias random walk [rad/s^2/sqrt(Hz)]",
              float_range=(0.0, 1.0), dynamic=True),
    ParamSpec("noise.accel_bias_rw", _NOISE.accel_bias_rw, "accelerometer bias random walk [m/s^3/sqrt(Hz)]",
              float_range=(0.0, 10.0), dynamic=True),
    ParamSpec("estimator.imu_buffer_len", _EST.imu_buffer_len, "IMU ring-buffer capacity [samples]",
              int_range=(16, 1_000_000, 1), dynamic=True),
    ParamSpec("estimator.max_pending_frames", _EST.max_pending_frames,
              "frames waiting for IMU coverage inside the estimator; beyond it the oldest is dropped",
              int_range=(1, 64, 1), dynamic=True),
    ParamSpec("estimator.frame_wait_timeout_s", _EST.frame_wait_timeout_s,
              "a frame waits at most this long [s, stream time] for IMU, then runs vision-only",
              float_range=(1e-3, 10.0), dynamic=True),
    ParamSpec("estimator.imu_absent_s", _EST.imu_absent_s,
              "newest IMU older than this [s] before the frame: vision-only at once (no wait)",
              float_range=(1e-3, 60.0), dynamic=True),
    ParamSpec("estimator.max_imu_gap_s", _EST.max_imu_gap_s,
              "an IMU gap longer than this [s] inside a frame interval: that pair is vision-only",
              float_range=(1e-4, 10.0), dynamic=True),
    ParamSpec("estimator.backwards_jump_s", _EST.backwards_jump_s,
              "a stamp older than the newest by more than this [s] is a time jump (filter reset)",
              float_range=(1e-3, 3600.0), dynamic=True),
    ParamSpec("estimator.long_gap_s", _EST.long_gap_s, "frames further apart than this [s] reset the filter",
              float_range=(1e-3, 3600.0), dynamic=True),
    ParamSpec("estimator.vg_init", _EST.vg_init,
              "filter initialisation of velocity/gravity: alignment (visual-inertial, first ~1 s), nets (v/g "
              "heads trained from sensors), or static (rig starts at rest)",
              choices=VG_INITS, dynamic=True),
    ParamSpec("estimator.gravity_align_odom", _EST.gravity_align_odom,
              "start odom gravity-aligned (z up, yaw 0) instead of at the first base_link pose", dynamic=True),
    ParamSpec("estimator.unmodelled_accel", _EST.unmodelled_accel,
              "[m/s^2/sqrt(Hz)] added in quadrature to noise.accel_noise in the filter: the correlated "
              "velocity errors a white-noise IMU model leaves out (keeps the fused covariance honest); 0 = off",
              float_range=(0.0, 100.0), dynamic=True),
    ParamSpec("estimator.align_window_s", _EST.align_window_s,
              "visual-inertial alignment window [s] that starts the filter (the pose net alone until then)",
              float_range=(0.1, 60.0), dynamic=True),
    ParamSpec("estimator.align_max_window_s", _EST.align_max_window_s,
              "an ill-conditioned alignment grows its window up to this [s], then slides",
              float_range=(0.1, 600.0), dynamic=True),
    ParamSpec("estimator.align_fix_scale", float(_EST.align_fix_scale or 0.0),
              "scale of the pose net's translations in the alignment (1.0: metric nets); 0 = estimate it "
              "(needs excitation: handheld/drone motion)", float_range=(0.0, 100.0), dynamic=True),
    ParamSpec("estimator.align_min_condition", _EST.align_min_condition,
              "conditioning the alignment needs (1/condition ~ worst 1-sigma of gravity direction [rad])",
              float_range=(0.0, 1e6), dynamic=True),
    ParamSpec("estimator.align_smooth_min_intervals", _EST.align_smooth_min_intervals,
              "while the alignment window fills, publish the newest translation from a solve of the window so "
              "far (the visual translations smoothed through the IMU) once it holds this many intervals; 0 = "
              "off (the visual translation)", int_range=(0, 1000, 1), dynamic=True),
    ParamSpec("estimator.nis_gate", float(_EST.nis_gate or 0.0),
              "chi^2 (6 dof) gate on a pose-net update's NIS (22.46 = 99.9 %); 0 = never gate",
              float_range=(0.0, 1e6), dynamic=True),
    ParamSpec("estimator.pose_scale_std", _EST.pose_scale_std,
              "relative 1-sigma of the pose net's translation scale error (consider term Gamma_t + s^2 p p^T)",
              float_range=(0.0, 0.99), dynamic=True),
    ParamSpec("estimator.pose_var_scale", list(_EST.pose_var_scale),
              "six factors on the diagonal of the pose net's covariance [rx, ry, rz, tx, ty, tz] (camera axes) as "
              "the filter uses it: a correction on top of the model's own calibration (default ones)",
              dynamic=True),
    ParamSpec("estimator.pose_noise_adapt", _EST.pose_noise_adapt,
              "match the pose net's measurement covariance per axis to its residuals against the IMU prediction, "
              "online (an upper bound on its error on this rig)", dynamic=True),
    ParamSpec("estimator.pose_noise_window", _EST.pose_noise_window,
              "running-mean length [frames] of that adaptation", float_range=(1.0, 1e6), dynamic=True),
    ParamSpec("estimator.pose_noise_warmup", _EST.pose_noise_warmup,
              "residuals the adaptation needs before it changes the covariance", int_range=(1, 100000, 1),
              dynamic=True),
    ParamSpec("estimator.pose_noise_settle", _EST.pose_noise_settle,
              "residuals after each filter start the adaptation does not use (they hold the start's error)",
              int_range=(0, 100000, 1), dynamic=True),
    ParamSpec("estimator.use_gnss", _EST.use_gnss,
              "use GNSS velocity messages on gnss/velocity (geometry_msgs/TwistWithCovarianceStamped) as speed "
              "updates |v| of the filter; without messages nothing changes", dynamic=True),
    ParamSpec("estimator.gnss_vertical", _EST.gnss_vertical,
              "also use the GNSS's vertical speed (along the filter's gravity: frame-free too)", dynamic=True),
    ParamSpec("estimator.gnss_nis_gate", -1.0 if _EST.gnss_nis_gate is None else _EST.gnss_nis_gate,
              "nis_gate of the filter while GNSS speed arrives (chi^2 6 dof); 0 = never gate; -1 = same as "
              "estimator.nis_gate", float_range=(-1.0, 1e6), dynamic=True),
    ParamSpec("estimator.gnss_time_offset_s", _EST.gnss_time_offset_ns * 1e-9,
              "GNSS receiver clock offset [s]: t_gnss = t_camera + offset", float_range=(-10.0, 10.0), dynamic=True),
    ParamSpec("estimator.gnss_min_speed_m_s", _EST.gnss_min_speed_m_s,
              "no GNSS speed update below this speed [m/s] (|v| is biased near 0)", float_range=(0.0, 100.0),
              dynamic=True),
    ParamSpec("estimator.gnss_gate", float(_EST.gnss_gate or 0.0),
              "chi^2 (1 dof) gate on a GNSS speed update's NIS (10.83 = 99.9 %); 0 = never gate",
              float_range=(0.0, 1e6), dynamic=True),
    ParamSpec("estimator.gnss_var_floor", _EST.gnss_var_floor,
              "lower bound [(m/s)^2] of the speed variance from the message covariance (also for 'unknown')",
              float_range=(1e-12, 100.0), dynamic=True),
    ParamSpec("estimator.gnss_unmodelled_accel", -1.0 if _EST.gnss_unmodelled_accel is None
              else _EST.gnss_unmodelled_accel,
              "unmodelled_accel [m/s^2/sqrt(Hz)] of the filter while GNSS speed arrives; -1 = same as "
              "estimator.unmodelled_accel", float_range=(-1.0, 100.0), dynamic=True),
    ParamSpec("estimator.gnss_pose_scale_std", -1.0 if _EST.gnss_pose_scale_std is None
              else _EST.gnss_pose_scale_std,
              "pose_scale_std of the filter while GNSS speed arrives; -1 = same as estimator.pose_scale_std",
              float_range=(-1.0, 0.99), dynamic=True),
    ParamSpec("estimator.gnss_refine_alignment", _EST.gnss_refine_alignment,
              "re-solve the alignment's gravity/velocity with the GNSS speeds of its window", dynamic=True),
    ParamSpec("estimator.nonholonomic_std", float(_EST.nonholonomic_std or 0.0),
              "[m/s] wheeled vehicles only: 'no side slip, no vertical speed' of base_link as a pseudo-measurement "
              "of the filter, with GNSS and without (the vertical axis: estimator.nonholonomic_vertical_std); 0 = off "
              "(handheld rigs and drones violate it)",
              float_range=(0.0, 100.0), dynamic=True),
    ParamSpec("estimator.nonholonomic_vertical_std", -1.0 if _EST.nonholonomic_vertical_std is None
              else _EST.nonholonomic_vertical_std,
              "[m/s] with nonholonomic_std: 1-sigma of the constraint's vertical axis "
              "(config/estimator/wheeled_vehicle.yaml: 0.08); -1 = same as estimator.nonholonomic_std",
              float_range=(-1.0, 100.0), dynamic=True),
    ParamSpec("estimator.gnss_nonholonomic_vertical_std", -1.0 if _EST.gnss_nonholonomic_vertical_std is None
              else _EST.gnss_nonholonomic_vertical_std,
              "[m/s] the same for the GNSS-aided filter (config/estimator/wheeled_vehicle.yaml: 0.04); -1 = same as "
              "estimator.nonholonomic_vertical_std", float_range=(-1.0, 100.0), dynamic=True),
    ParamSpec("estimator.nonholonomic_yaw_std", _EST.nonholonomic_yaw_std,
              "[rad] with nonholonomic_std: 1-sigma of the unobserved yaw between base_link's x axis and the "
              "direction of travel (a real car's ~0.0087); the published covariances consider it; 0 = off",
              float_range=(0.0, 0.5), dynamic=True),
    ParamSpec("estimator.nonholonomic_yaw_estimate", _EST.nonholonomic_yaw_estimate,
              "with nonholonomic_std and visual_translation tracks: learn that yaw online from the tracks' "
              "direction of travel (nonholonomic_yaw_std its prior); the constraint turns by the estimate and "
              "the covariances consider its remaining 1-sigma", dynamic=True),
    ParamSpec("estimator.nonholonomic_yaw_walk", _EST.nonholonomic_yaw_walk,
              "[rad/sqrt(s)] random walk of the learned yaw (slip that varies over seconds)",
              float_range=(0.0, 1.0), dynamic=True),
    ParamSpec("estimator.visual_translation", _EST.visual_translation,
              "translation of the visual measurement: tracks (Lucas-Kanade tracks lifted with the predicted "
              "depth, the gyro's rotation; the pose net's where they fail; ~9 ms per frame), or pose_net",
              choices=VISUAL_TRANSLATIONS, dynamic=True),
    ParamSpec("estimator.tracks_rel_sigma", list(_EST.tracks_rel_sigma),
              "with visual_translation tracks: the tracks' translation error the filter is told, relative 1-sigmas of "
              "the step [along, sideways, vertical] (white-noise equivalents; measure a rig's with python -m "
              "benchmarks.tracks_noise)", dynamic=True),
    ParamSpec("estimator.online_scale", _EST.online_scale,
              "the depth net's scale on this drive measured at run time and applied to the published depth: imu "
              "(free-scale visual-inertial alignment of the tracks' translations), gnss (GNSS distance over the "
              "tracks' translations), off, or auto (= imu for a model trained with velocity_source imu)",
              choices=ONLINE_SCALES, dynamic=True),
    ParamSpec("estimator.online_scale_window_s", _EST.online_scale_window_s,
              "[s] span of one online_scale alignment window", float_range=(0.5, 30.0), dynamic=True),
    ParamSpec("estimator.online_scale_every", _EST.online_scale_every,
              "[frames] intervals between two online_scale window solves", int_range=(1, 1000, 1), dynamic=True),
    ParamSpec("estimator.online_scale_min_condition", _EST.online_scale_min_condition,
              "excitation (alignment condition) an online_scale imu window needs; car motion stays below ~15",
              float_range=(0.0, 1e6), dynamic=True),
    ParamSpec("estimator.online_scale_apply_std", _EST.online_scale_apply_std,
              "relative 1-sigma at which the online scale is applied", float_range=(0.001, 1.0), dynamic=True),
    ParamSpec("estimator.online_scale_max_window_std", _EST.online_scale_max_window_std,
              "largest relative 1-sigma of an online_scale window that is used (weakly excited ones are not)",
              float_range=(0.001, 1.0), dynamic=True),
    ParamSpec("estimator.online_scale_walk", _EST.online_scale_walk,
              "[1/sqrt(s)] random walk of the online log-scale between windows", float_range=(0.0, 1.0),
              dynamic=True),
    ParamSpec("estimator.odom_scale_std", _EST.odom_scale_std,
              "relative 1-sigma of the correlated (scale-like) odometry translation error without GNSS: the "
              "published pose covariance adds s^2 p p^T so it grows with the distance like the drift; 0 = off",
              float_range=(0.0, 1.0), dynamic=True),
    ParamSpec("estimator.gnss_odom_scale_std", _EST.gnss_odom_scale_std,
              "odom_scale_std while GNSS speed arrives", float_range=(0.0, 1.0), dynamic=True),
    ParamSpec("estimator.parallel_nets", _EST.parallel_nets,
              "run the pose net in a second thread beside the depth net: auto = on for the CPU when it has at "
              "least twice the torch threads in cores", choices=PARALLEL_NETS, dynamic=True),
    ParamSpec("estimator.random_preset", "cpu", "model preset of checkpoint 'random' (cpu or paper)",
              dynamic=True),
    ParamSpec("estimator.seed", _EST.seed, "seed of checkpoint 'random'", int_range=(0, 2**31 - 1, 1), dynamic=True),
    ParamSpec("odom_frame", "odom", "REP 105 odometry frame (header of ~/odometry and ~/ego_motion's parent)"),
    ParamSpec("base_frame", "base_link", "REP 105 robot frame (child of ~/odometry); the IMU frame of the rig"),
    ParamSpec("compressed", False, "subscribe sensor_msgs/CompressedImage on image/compressed instead of image"),
    ParamSpec("publish.colored", True, "publish ~/depth/colored (rgb8 preview; computed only while subscribed)"),
    ParamSpec("publish.points", False, "publish ~/points (sensor_msgs/PointCloud2 from the depth)"),
    ParamSpec("publish.points_stride", 2, "use every n-th pixel (both directions) for ~/points",
              int_range=(1, 64, 1)),
    ParamSpec("publish.tf", True, "broadcast TF odom -> base_link (only where tf2_ros is importable)"),
    ParamSpec(
        "frame_queue", 1,
        "images waiting for inference: 1 = only the newest (stale frames dropped, lowest latency); more = "
        "bursts processed in order, oldest dropped beyond it (bag tests, offline-like use)",
        int_range=(1, 1000, 1),
    ),
    ParamSpec(
        "nets_ahead", True,
        "run the networks on a frame while it waits for its IMU coverage (the filter then runs when the IMU "
        "arrives; results unchanged)",
    ),
    ParamSpec(
        "imu_batch_s", 0.02,
        "the executor takes IMU messages at most this often [s], all queued ones at once: fewer wake-ups of "
        "the executor thread (0.22-0.29 -> 0.12-0.13 of a core at 200 Hz) for up to this much later IMU coverage; 0 = "
        "one wake-up per message",
        float_range=(0.0, 0.1),
    ),
    ParamSpec("diagnostics_period_s", 1.0, "period of /diagnostics [s]", float_range=(0.1, 60.0)),
    *(
        spec
        for topic in _QOS_TOPICS
        for spec in (
            ParamSpec(
                f"qos.{topic}.reliability", "reliable" if topic == "outputs" else "best_effort",
                "QoS reliability of " + ("the published topics" if topic == "outputs" else f"the {topic} subscription"),
                choices=("best_effort", "reliable"),
            ),
            ParamSpec(
                f"qos.{topic}.depth", 1000 if topic == "imu" else (10 if topic in ("outputs", "gnss") else 5),
                "QoS history depth (keep last) [messages]", int_range=(1, 100000, 1),
            ),
        )
    ),
)
SPECS: dict[str, ParamSpec] = {spec.name: spec for spec in PARAMETERS}


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    text = spec.description
    if spec.choices:
        text += f" (one of: {', '.join(spec.choices)})"
    desc = ParameterDescriptor(description=text, read_only=not spec.dynamic)
    if spec.int_range is not None:
        lo, hi, step = spec.int_range
        desc.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=step)]
    if spec.float_range is not None:
        desc.floating_point_range = [
            FloatingPointRange(from_value=spec.float_range[0], to_value=spec.float_range[1], step=0.0)
        ]
    if isinstance(spec.default, list):
        desc.type = ParameterType.PARAMETER_DOUBLE_ARRAY
        desc.dynamic_typing = True  # accept [1, 0, ...] written as integers in YAML
    elif isinstance(spec.default, float):
        desc.type = ParameterType.PARAMETER_DOUBLE
        desc.dynamic_typing = True  # accept -p imu_batch_s:=0 (an integer); params_from_values checks and converts
    return desc


def _as_float(name: str, value: Any) -> float:
    """A float parameter's value: integers are taken (``-p x:=0``), anything else is a one-line error; its
    ``float_range`` is checked here too (rclpy checks it for double values only)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(f"parameter {name} must be a number, got {value!r}")
    out = float(value)
    rng = SPECS[name].float_range
    if rng is not None and not rng[0] <= out <= rng[1]:
        raise ParameterError(f"parameter {name} = {out} is outside its range [{rng[0]}, {rng[1]}]")
    return out


def declare_parameters(node: Node) -> None:
    """Declare every parameter of :data:`PARAMETERS` on ``node`` (values from --params-file win)."""
    for spec in PARAMETERS:
        node.declare_parameter(spec.name, spec.default, _descriptor(spec))


def check_value(name: str, value: Any) -> None:
    """Raise ParameterError when ``value`` is not allowed for parameter ``name`` (choices, T_cam_imu)."""
    spec = SPECS[name]
    if spec.choices is not None and value not in spec.choices:
        raise ParameterError(f"parameter {name} = {value!r} is not one of {', '.join(spec.choices)}")
    if name in ("T_cam_imu", "T_base_imu"):
        extrinsics_matrix(list(value), name)


def extrinsics_matrix(values: list[float], name: str = "T_cam_imu") -> np.ndarray | None:
    """A rigid transform from 16 row-major values or [x, y, z, qx, qy, qz, qw]; None for the default [0.0]."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.size <= 1:
        return None
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} has non-finite values {values}")
    if arr.size == 16:
        T_cb = arr.reshape(4, 4)
        R = T_cb[:3, :3]
        if not np.allclose(T_cb[3], [0, 0, 0, 1]) or not np.allclose(R @ R.T, np.eye(3), atol=1e-4) \
                or np.linalg.det(R) < 0:
            raise ParameterError(f"{name} (16 values) must be a rigid transform: orthonormal R, last row 0 0 0 1")
        return T_cb
    if arr.size == 7:
        norm = float(np.linalg.norm(arr[3:]))
        if abs(norm - 1.0) > 1e-3:
            raise ParameterError(f"{name} quaternion [qx, qy, qz, qw] has norm {norm:.4f}; it must be unit")
        T_cb = np.eye(4)
        T_cb[:3, :3] = quat_to_matrix(arr[3:])
        T_cb[:3, 3] = arr[:3]
        return T_cb
    raise ParameterError(f"{name} needs 16 values (row-major 4x4) or 7 ([x y z qx qy qz qw]), got {arr.size}")


@dataclass
class QosSettings:
    """Reliability and history depth of one topic group."""

    reliability: str
    depth: int

    def profile(self) -> QoSProfile:
        """The rclpy QoS profile (keep-last, volatile)."""
        rel = ReliabilityPolicy.RELIABLE if self.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.depth, reliability=rel)


@dataclass
class NodeParams:
    """All parameters of the node, typed: the estimator's config plus the ROS-side settings."""

    estimator: EstimatorConfig
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    compressed: bool = False
    publish_colored: bool = True
    publish_points: bool = False
    points_stride: int = 2
    publish_tf: bool = True
    diagnostics_period_s: float = 1.0
    frame_queue: int = 1
    imu_batch_s: float = 0.02
    nets_ahead: bool = True
    threads: int = 0
    qos: dict[str, QosSettings] = field(default_factory=dict)


def read_parameters(node: Node) -> NodeParams:
    """The node's current parameter values as :class:`NodeParams` (validated)."""
    values = {spec.name: node.get_parameter(spec.name).value for spec in PARAMETERS}
    return params_from_values(values)


def estimator_config_from_values(merged: dict[str, Any]) -> EstimatorConfig:
    """Map the node parameters onto :class:`EstimatorConfig` (1:1 apart from units and spelling)."""
    checkpoint = str(merged["checkpoint"]).strip()
    width, height = int(merged["input_width"]), int(merged["input_height"])
    if (width == 0) != (height == 0):
        raise ParameterError(f"set both input_width and input_height (or both 0), got {width}x{height}")
    T_cb = extrinsics_matrix(list(merged["T_cam_imu"]))
    T_base_imu = extrinsics_matrix(list(merged["T_base_imu"]))
    max_depth = float(merged["max_depth_m"])
    preset = str(merged["estimator.random_preset"]).strip()
    values: dict[str, Any] = {
        "checkpoint": checkpoint or None,
        "device": str(merged["device"]),
        "precision": str(merged["precision"]),
        "backend": str(merged["backend"]),
        "input_size": (height, width) if width else None,
        "depth_at_input_resolution": merged["output_resolution"] == "input",
        "max_output_depth_m": max_depth if max_depth > 0 else None,
        "T_cb": T_cb if T_cb is not None else np.eye(4),
        "T_base_imu": T_base_imu if T_base_imu is not None else np.eye(4),
        "time_offset_ns": round(float(merged["time_offset_s"]) * 1e9),
        "imu_noise": ImuNoise(**{k.split(".", 1)[1]: float(v) for k, v in merged.items() if k.startswith("noise.")}),
        "random_preset": preset or None,
    }
    for name, value in merged.items():
        if name.startswith("estimator.") and name != "estimator.random_preset":
            values[name.split(".", 1)[1]] = value
    # ROS parameters have no null: 0 / -1 mean "off" / "the same" (see the descriptions)
    for name in ("align_fix_scale", "nis_gate", "gnss_gate", "nonholonomic_std"):
        if name in values and float(values[name]) <= 0:
            values[name] = None
    for name in ("gnss_unmodelled_accel", "gnss_pose_scale_std", "gnss_nis_gate", "nonholonomic_vertical_std",
                 "gnss_nonholonomic_vertical_std"):
        if name in values and float(values[name]) < 0:
            values[name] = None
    if values.get("gnss_nis_gate") is not None and float(values["gnss_nis_gate"]) == 0:
        values["gnss_nis_gate"] = 1e12  # "never gate" even when nis_gate is set
    if "gnss_time_offset_s" in values:
        values["gnss_time_offset_ns"] = round(float(values.pop("gnss_time_offset_s")) * 1e9)
    try:
        return EstimatorConfig.from_dict(values)
    except DynaDepthError as err:
        raise ParameterError(f"invalid estimator parameters: {err}") from err


def params_from_values(values: dict[str, Any]) -> NodeParams:
    """Build :class:`NodeParams` from a {dotted name: value} dict (missing names take defaults).

    Unknown names are rejected (a typo in a params file would otherwise be ignored silently).
    """
    unknown = sorted(set(values) - set(SPECS) - {"use_sim_time"})
    if unknown:
        raise ParameterError(f"unknown depth_node parameter(s) {unknown}; see config/depth_node.yaml")
    merged = {spec.name: spec.default for spec in PARAMETERS}
    merged.update({k: v for k, v in values.items() if k in SPECS})
    for name, value in merged.items():
        if isinstance(SPECS[name].default, float):
            merged[name] = value = _as_float(name, value)
        check_value(name, value)
    return NodeParams(
        estimator=estimator_config_from_values(merged),
        odom_frame=str(merged["odom_frame"]),
        base_frame=str(merged["base_frame"]),
        compressed=bool(merged["compressed"]),
        publish_colored=bool(merged["publish.colored"]),
        publish_points=bool(merged["publish.points"]),
        points_stride=int(merged["publish.points_stride"]),
        publish_tf=bool(merged["publish.tf"]),
        diagnostics_period_s=float(merged["diagnostics_period_s"]),
        frame_queue=int(merged["frame_queue"]),
        imu_batch_s=float(merged["imu_batch_s"]),
        nets_ahead=bool(merged["nets_ahead"]),
        threads=int(merged["threads"]),
        qos={
            topic: QosSettings(str(merged[f"qos.{topic}.reliability"]), int(merged[f"qos.{topic}.depth"]))
            for topic in _QOS_TOPICS
        },
    )


def parameters_to_yaml_dict(node: Node, node_name: str = "depth_node") -> dict[str, Any]:
    """The node's declared parameters as a nested ``--params-file`` dict (like ``ros2 param dump``)."""
    nested: dict[str, Any] = {}
    for spec in PARAMETERS:
        value = node.get_parameter(spec.name).value
        if hasattr(value, "tolist"):
            value = value.tolist()
        elif isinstance(value, (list, tuple)) or type(value).__name__ == "array":
            value = list(value)
        parts = spec.name.split(".")
        cursor = nested
        for part in parts[:-1]:
            cursor = cursor.setdefault(part, {})
        cursor[parts[-1]] = value
    return {node_name: {"ros__parameters": nested}}


def flatten_yaml_parameters(data: dict[str, Any], node_name: str = "depth_node") -> dict[str, Any]:
    """{dotted name: value} of a ``--params-file`` dict (the inverse of :func:`parameters_to_yaml_dict`)."""
    params = data.get(node_name, data.get("/**", {})).get("ros__parameters", {})
    flat: dict[str, Any] = {}

    def walk(prefix: str, tree: dict[str, Any]) -> None:
        for key, value in tree.items():
            name = f"{prefix}{key}"
            if isinstance(value, dict):
                walk(name + ".", value)
            else:
                flat[name] = value

    walk("", params)
    return flat


def validate_changes(current: dict[str, Any], changes: dict[str, Any]) -> tuple[NodeParams | None, str]:
    """Run-time parameter changes: ``(new NodeParams, "")`` or ``(None, reason)`` (bad value, missing checkpoint).

    ``current``: every declared parameter's value; ``changes``: the changed ones (unknown names ignored).
    """
    values = dict(current)
    values.update({k: v for k, v in changes.items() if k in SPECS})
    try:
        new = params_from_values(values)
    except DynaDepthError as err:
        return None, str(err)
    ckpt = new.estimator.checkpoint
    if ckpt not in (None, RANDOM_CHECKPOINT) and not Path(ckpt).is_file():
        return None, f"checkpoint {ckpt} does not exist"
    return new, ""

