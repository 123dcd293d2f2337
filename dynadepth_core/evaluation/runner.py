"""Run the node's estimator over a bag and collect what the metrics need (``dynadepth eval``).

One pass over the bag in header-stamp order, exactly as the node sees the streams: IMU samples go
to :meth:`Estimator.feed_imu`, images (optionally degraded, :mod:`.degrade`) to
:meth:`Estimator.feed_image`; every result gives the depth of its frame and the fused motion
``T_ck_ck1`` (+ covariance) since the previous processed frame, with the pose net's own estimate
and the IMU-only prior beside it (``EstimatorResult.T_ck_ck1_vision`` / ``T_ck_ck1_imu``).

Ground truth: depth images (``/ground_truth/depth``, 32FC1/16UC1) or lidar scans (PointCloud2,
projected with :func:`.velodyne.project_velodyne`) matched to frames by stamp, and
``nav_msgs/Odometry`` poses (``/ground_truth/odom``) interpolated at the frame stamps. Extrinsics
come from ``/tf_static``.

A vision-only baseline model (``baseline_checkpoint``, e.g. a monodepth2-style model without IMU)
can be scored on the same frames for the scale-ratio histogram (paper Fig. 1b).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.data.schema import DEFAULT_TOPICS, BagTopics
from dynadepth_core.evaluation.bag_context import BagContext
from dynadepth_core.evaluation.degrade import DEGRADATIONS, degrade_image
from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.gt import GroundTruthTrajectory, StampMatcher
from dynadepth_core.evaluation.metrics import DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M, DepthAccumulator
from dynadepth_core.evaluation.velodyne import pointcloud2_xyz, project_velodyne

__all__ = ["EvalOptions", "EvalRun", "SampleFrame", "run_evaluation"]

MOTION_SOURCES = ("fused", "fused_gnss", "vision", "pose_net", "imu", "gnss", "filter_prior")
"""``fused`` the estimator's camera + IMU filter (without GNSS: what a VIO user gets;
``EstimatorResult.T_ck_ck1_vio`` while the GNSS-aided filter runs beside it); ``fused_gnss`` the
published, GNSS-speed-aided filter (only when the bag has GNSS velocity and it was used);
``vision`` the visual measurement the filter fused (the pose net's rotation with the translation of
``visual_translation``: by default the tracks', which use the gyro's rotation); ``pose_net`` the pose
net alone (``T_ck_ck1_pose_net``); ``imu`` IMU-only strapdown dead reckoning from the filter's
initialisation (the visual-inertial alignment of the first ~1 s, never updated by vision:
``T_ck_ck1_dead_reckoning``); ``gnss`` GNSS velocity integrated with the gyro attitude
(``T_ck_ck1_gnss``); ``filter_prior`` the filter's own IMU prediction of each interval from the
fused state (``T_ck_ck1_imu``)."""
_LOG = logging.getLogger("dynadepth.eval")


@dataclass
class EvalOptions:
    """What ``dynadepth eval`` evaluates and how (CLI options map 1:1)."""

    bag: Path
    checkpoint: str | None = None
    baseline_checkpoint: str | None = None
    max_frames: int | None = None
    degrade: str = "none"
    degrade_seed: int = 0
    gt_topic: str | None = None
    crop: str = "garg"
    min_depth: float = DEFAULT_MIN_DEPTH_M
    max_depth: float = DEFAULT_MAX_DEPTH_M
    device: str = "auto"
    topics: BagTopics = DEFAULT_TOPICS
    mapping: str | None = None
    gt_tolerance_s: float = 0.02
    report_samples: int = 4
    estimator_options: dict[str, Any] = field(default_factory=dict)
    progress: bool = True

    def validate(self) -> None:
        """Raise :class:`EvaluationError` for a bad option value (naming the option)."""
        if self.degrade not in DEGRADATIONS:
            raise EvaluationError(f"--degrade {self.degrade!r}: use one of {', '.join(DEGRADATIONS)}")
        if self.crop not in ("garg", "none"):
            raise EvaluationError(f"--crop {self.crop!r}: use garg or none")
        if not 0 <= self.min_depth < self.max_depth:
            raise EvaluationError(f"--max-depth {self.max_depth} must be above the minimum depth {self.min_depth}")
        if self.max_frames is not None and self.max_frames < 2:
            raise EvaluationError(f"--max-frames {self.max_frames}: need at least 2 frames (one interval)")


@dataclass
class SampleFrame:
    """One frame kept for the report's depth strip."""

    index: int
    stamp_ns: int
    image: np.ndarray  # (H, W, 3) uint8, as fed to the networks (degraded if asked)
    pred: np.ndarray | None = None  # (H, W) metres
    gt: np.ndarray | None = None  # (H, W) metres, NaN invalid
    baseline: np.ndarray | None = None


@dataclass
class EvalRun:
    """Everything collected by one pass (numpy, float64 poses)."""

    options: EvalOptions
    frames: int = 0
    depth: DepthAccumulator = field(default_factory=DepthAccumulator)
    baseline_depth: DepthAccumulator | None = None
    depth_online_scaled: DepthAccumulator | None = None  # the frames whose depth carried an online scale != 1
    result_stamps_ns: list[int] = field(default_factory=list)
    interval_stamps_ns: list[tuple[int, int]] = field(default_factory=list)
    motions: dict[str, list[np.ndarray]] = field(default_factory=lambda: {s: [] for s in MOTION_SOURCES})
    covs: dict[str, list[np.ndarray | None]] = field(default_factory=lambda: {s: [] for s in MOTION_SOURCES})
    gain_norm: list[float] = field(default_factory=list)
    nis: list[float] = field(default_factory=list)
    vision_only: int = 0
    resets: int = 0
    gated: int = 0
    gnss_aided: int = 0
    gnss_gated: int = 0
    gnss_messages: int = 0
    gt_trajectory: GroundTruthTrajectory = field(default_factory=GroundTruthTrajectory)
    gt_depth_kind: str = "none"
    samples: list[SampleFrame] = field(default_factory=list)
    unmatched_gt_depth: int = 0
    warnings: list[str] = field(default_factory=list)
    inference: dict[str, Any] = field(default_factory=dict)
    alignment: dict[str, Any] | None = None
    online_scale: dict[str, Any] | None = None  # the estimator's online depth scale (None when off)
    mount_yaw: dict[str, Any] | None = None  # the learned direction of travel (None when off)
    depth_scales: list[float] = field(default_factory=list)  # the scale applied to each result's depth
    scored_depth_scales: list[float] = field(default_factory=list)  # ... to each scored image (depth.ratios' order)
    odometry: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # stamp -> T_odom_base, cov
    T_cb: np.ndarray = field(default_factory=lambda: np.eye(4))

    def warn(self, text: str) -> None:
        """Record a warning (kept in the JSON, and logged to stderr)."""
        self.warnings.append(text)
        _LOG.warning(text)


def _as_list(out: Any) -> list[Any]:
    """Normalise an estimator return (None, one result, or a list of results) to a list."""
    if out is None:
        return []
    if isinstance(out, list | tuple):
        return [r for r in out if r is not None]
    return [out]


def _make_estimator(options: EvalOptions, ctx: BagContext) -> Any:
    from dynadepth_core.estimator import Estimator, EstimatorConfig

    # baselines: the IMU-only, camera + IMU and GNSS dead-reckoning rows are scored beside the fused one
    values: dict[str, Any] = {"checkpoint": options.checkpoint, "device": options.device, "T_cb": ctx.T_cb,
                              "baselines": True}
    if ctx.imu_frame:  # base_link axes for the optional wheeled-vehicle constraint (as ``dynadepth replay``)
        try:
            values["T_base_imu"] = ctx.tree.lookup(ctx.frames.base.lstrip("/"), ctx.imu_frame)
        except EvaluationError:
            pass
    values.update(options.estimator_options)
    return Estimator(EstimatorConfig(**values))


class _Baseline:
    """A second (vision-only) model scored on the same frames; depth only."""

    def __init__(self, path: str, device: str) -> None:
        import torch

        from dynadepth_core.training.checkpoint import load_model

        self.torch = torch
        self.device = torch.device("cuda" if device in ("auto", "cuda") and torch.cuda.is_available() else "cpu")
        self.model, _, _ = load_model(path, self.device)
        self.model.eval()

    def depth(self, rgb: np.ndarray, calibration: Any = None) -> np.ndarray:
        """Metric depth (H, W) of ``rgb`` (H, W, 3) uint8; ``calibration`` (its ``K``, ``width``) is
        needed by a focal-normalised model, whose depth scales with ``fx / W``."""
        torch = self.torch
        img = torch.from_numpy(rgb).to(self.device).permute(2, 0, 1)[None].float() / 255.0
        K = None
        if calibration is not None:
            K = torch.as_tensor(np.asarray(calibration.K, np.float32), device=self.device)
            calib_w = int(getattr(calibration, "width", 0) or rgb.shape[1])
            K = K * (rgb.shape[1] / calib_w)  # only fx / W matters: K at the image's width
        with torch.inference_mode():  # predict_depth resizes to the net's size and back
            depth = self.model.predict_depth(img, K)
        return depth[0, 0].float().cpu().numpy().astype(np.float32)


def _sample_indices(total: int, count: int) -> set[int]:
    if total <= 0 or count <= 0:
        return set()
    return {round(float(i)) for i in np.linspace(0, total - 1, min(count, total))}


def _record_result(run: EvalRun, result: Any, previous_stamp: int | None) -> None:
    flags = result.flags
    run.vision_only += int(bool(flags.vision_only) and not flags.first_frame)
    run.resets += int(bool(flags.reset))
    run.gated += int(bool(getattr(flags, "gated", False)))
    run.result_stamps_ns.append(int(result.stamp_ns))
    run.odometry[int(result.stamp_ns)] = (np.asarray(result.T_odom_base, dtype=np.float64),
                                          np.asarray(result.cov_pose, dtype=np.float64))
    if flags.first_frame or flags.reset or previous_stamp is None:
        return
    run.interval_stamps_ns.append((previous_stamp, int(result.stamp_ns)))
    run.gnss_aided += int(bool(getattr(flags, "gnss_aided", False)))
    run.gnss_gated += int(bool(getattr(flags, "gnss_gated", False)))
    vio = np.asarray(getattr(result, "T_ck_ck1_vio", np.full((4, 4), np.nan)), dtype=np.float64)
    has_vio = bool(np.isfinite(vio).all())  # a GNSS-aided filter ran beside the camera + IMU one
    run.motions["fused"].append(vio if has_vio else np.asarray(result.T_ck_ck1, dtype=np.float64))
    run.covs["fused"].append(np.asarray(result.cov_ck_ck1_vio if has_vio else result.cov_ck_ck1, dtype=np.float64))
    run.motions["fused_gnss"].append(np.asarray(result.T_ck_ck1, dtype=np.float64))
    run.covs["fused_gnss"].append(np.asarray(result.cov_ck_ck1, dtype=np.float64))
    run.motions["vision"].append(np.asarray(result.T_ck_ck1_vision, dtype=np.float64))
    run.covs["vision"].append(np.asarray(result.cov_ck_ck1_vision, dtype=np.float64))
    run.motions["pose_net"].append(np.asarray(getattr(result, "T_ck_ck1_pose_net", result.T_ck_ck1_vision),
                                              dtype=np.float64))
    run.covs["pose_net"].append(np.asarray(getattr(result, "cov_ck_ck1_pose_net", result.cov_ck_ck1_vision),
                                           dtype=np.float64))
    nan4 = np.full((4, 4), np.nan)
    for source, T_name, cov_name in (("imu", "T_ck_ck1_dead_reckoning", "cov_ck_ck1_dead_reckoning"),
                                     ("gnss", "T_ck_ck1_gnss", "cov_ck_ck1_gnss"),
                                     ("filter_prior", "T_ck_ck1_imu", "cov_ck_ck1_imu")):
        run.motions[source].append(np.asarray(getattr(result, T_name, nan4), dtype=np.float64))
        cov = getattr(result, cov_name, None)
        run.covs[source].append(None if cov is None else np.asarray(cov, dtype=np.float64))
    run.gain_norm.append(float(result.gain_norm))
    run.nis.append(float(result.nis))


def _alignment_info(outcome: Any) -> dict[str, Any] | None:
    """The filter's visual-inertial initialisation (``Estimator.alignment``) as plain numbers."""
    if outcome is None or not hasattr(outcome, "fixed"):
        return None
    fixed, free = outcome.fixed, outcome.free
    return {
        "intervals": int(outcome.intervals), "window_s": float(outcome.window_s),
        "condition": float(fixed.condition), "residual_rms": float(fixed.residual_rms),
        "speed_m_s": float(np.linalg.norm(fixed.v_ck[-1])),
        "free_scale": None if free is None else float(free.scale),
        "free_scale_std": None if free is None else float(free.scale_std),
        "free_scale_ok": None if free is None else bool(free.ok),
        "gnss_refined": bool(getattr(outcome, "speed_refined", False)),
    }


def _online_scale_info(online: Any, applied: list[float], mode: str | None = None) -> dict[str, Any] | None:
    """The estimator's online depth scale (``Estimator.online_scale``) as plain numbers: the final
    estimate, its relative 1-sigma, windows used / rejected, the first result index it was applied to."""
    if online is None:
        return None
    snap = online.snapshot()
    first = next((i for i, s in enumerate(applied) if s != 1.0), None)
    return {
        "mode": mode, "estimate": snap.estimate, "rel_std": snap.rel_std, "applied": snap.applied,
        "final_scale": snap.scale,
        "windows_used": snap.windows_used, "windows_rejected": snap.windows_rejected,
        "windows_ill_conditioned": snap.windows_ill_conditioned,
        "first_applied_result": first, "results": len(applied),
    }


def _iter_progress(items: Iterable[Any], total: int, enabled: bool) -> Iterable[Any]:
    if not enabled:
        return items
    from dynadepth_core.progress import progress_bar

    return progress_bar(items, total=total, unit="msg", desc="eval", dynamic_ncols=True)


def run_evaluation(options: EvalOptions) -> EvalRun:
    """One pass of the estimator over ``options.bag``; returns the collected :class:`EvalRun`."""
    from dynadepth_core.data.bag_reader import BagReader, header_stamp_ns
    from dynadepth_core.data.convert import (
        compressed_to_rgb,
        depth_msg_to_m,
        gnss_velocity_msg_arrays,
        image_msg_to_rgb,
        imu_msg_arrays,
        odometry_msg_arrays,
        tf_static_to_transforms,
    )

    options.validate()
    run = EvalRun(options=options)
    run.depth = DepthAccumulator(options.min_depth, options.max_depth, options.crop)
    run.depth_online_scaled = DepthAccumulator(options.min_depth, options.max_depth, options.crop)
    baseline = None
    if options.baseline_checkpoint:
        baseline = _Baseline(options.baseline_checkpoint, options.device)
        run.baseline_depth = DepthAccumulator(options.min_depth, options.max_depth, options.crop)
    with BagReader(options.bag) as reader:
        ctx = BagContext(reader, options.topics, options.gt_topic, options.mapping, run.warn)
        estimator = _make_estimator(options, ctx)
        run.inference = estimator.inference_info
        total_frames = ctx.image_count if options.max_frames is None else min(ctx.image_count, options.max_frames)
        keep = _sample_indices(total_frames, options.report_samples)
        samples: dict[int, SampleFrame] = {}
        matcher = StampMatcher(tolerance_ns=int(options.gt_tolerance_s * 1e9))
        run.gt_depth_kind = "none" if ctx.gt_topic is None else ("lidar" if ctx.gt_is_cloud else "image")
        frame_index_of: dict[int, int] = {}
        previous_stamp: int | None = None
        baseline_preds: dict[int, np.ndarray] = {}
        scale_of: dict[int, float] = {}  # result stamp -> the online scale its depth carried

        def handle_results(results: list[Any]) -> None:
            nonlocal previous_stamp
            for result in results:
                _record_result(run, result, previous_stamp)
                run.depth_scales.append(float(getattr(result, "depth_scale", 1.0)))
                scale_of[int(result.stamp_ns)] = run.depth_scales[-1]
                previous_stamp = int(result.stamp_ns)
                index = frame_index_of.get(previous_stamp)
                if index in samples:
                    samples[index].pred = result.depth  # shown even when this frame has no ground truth
                if ctx.gt_topic is None:
                    continue
                pair = matcher.add_pred(int(result.stamp_ns), (int(result.stamp_ns), result.depth))
                if pair is not None:
                    score(*pair)

        def score(pred_item: tuple[int, np.ndarray], gt_depth: np.ndarray) -> None:
            stamp, pred = pred_item
            pred = _resize_like(pred, gt_depth)
            run.depth.add(pred, gt_depth)
            applied = scale_of.pop(stamp, 1.0)
            if run.depth.count > len(run.scored_depth_scales):  # scored (the accumulator may skip an image)
                run.scored_depth_scales.append(applied)
            if applied != 1.0 and run.depth_online_scaled is not None:
                run.depth_online_scaled.add(pred, gt_depth)
            base = baseline_preds.pop(stamp, None)
            if base is not None and run.baseline_depth is not None:
                run.baseline_depth.add(_resize_like(base, gt_depth), gt_depth)
            index = frame_index_of.get(stamp)
            if index in samples:
                samples[index].pred, samples[index].gt, samples[index].baseline = pred, gt_depth, base

        wanted = ctx.topics_to_read()
        stream = _iter_progress(reader.messages(wanted), sum(ctx.available[t][1] for t in wanted), options.progress)
        for topic, stamp, msg in stream:
            if topic == ctx.image_topic:
                if run.frames >= total_frames:
                    break
                rgb = compressed_to_rgb(msg) if ctx.compressed else image_msg_to_rgb(msg)
                rgb = degrade_image(rgb, options.degrade, options.degrade_seed, run.frames)
                frame_index_of[stamp] = run.frames
                if run.frames in keep:
                    samples[run.frames] = SampleFrame(run.frames, stamp, rgb)
                if baseline is not None and ctx.gt_topic is not None:
                    baseline_preds[stamp] = baseline.depth(rgb, ctx.calibration)
                    # bounded memory: a baseline prediction without ground truth after 5 s is dropped
                    for old in [s for s in baseline_preds if s < stamp - matcher.horizon_ns]:
                        del baseline_preds[old]
                run.frames += 1
                handle_results(_as_list(estimator.feed_image(stamp, rgb, ctx.calibration)))
            elif topic == ctx.imu_topic:
                t_ns, gyro, accel = imu_msg_arrays(msg)
                estimator.feed_imu(t_ns, gyro, accel)
                # a frame waiting for IMU coverage is processed as soon as the IMU reaches it (node behaviour)
                if estimator.has_ready_frame():
                    handle_results(_as_list(estimator.poll()))
            elif topic == ctx.gnss_topic:
                t_ns, v_enu, var = gnss_velocity_msg_arrays(msg)
                run.gnss_messages += 1
                if hasattr(estimator, "feed_gnss"):
                    estimator.feed_gnss(t_ns, v_enu, var)
            elif topic == ctx.odom_topic:
                t_ns, t_w_child, _, _ = odometry_msg_arrays(msg)
                if not run.gt_trajectory.child_frame:
                    run.gt_trajectory.child_frame = str(msg.child_frame_id).lstrip("/")
                run.gt_trajectory.add(t_ns, t_w_child)
            elif topic == ctx.gt_tf_topic:
                # TFMessage has no header: each TransformStamped carries its own stamp
                for tr, (parent, child, t_pc) in zip(msg.transforms, tf_static_to_transforms(msg)):
                    if parent == ctx.frames.odom.lstrip("/") and child == ctx.frames.base.lstrip("/"):
                        run.gt_trajectory.child_frame = child
                        run.gt_trajectory.add(header_stamp_ns(tr, stamp), t_pc)
            elif topic == ctx.gt_topic:
                gt = _gt_depth(msg, ctx, depth_msg_to_m)
                pair = matcher.add_gt(stamp, gt)
                if pair is not None:
                    score(*pair)
        handle_results(_as_list(estimator.flush()))
        if run.gnss_aided == 0:  # no GNSS used: the published filter is the camera + IMU one (row ``fused``)
            nan4 = np.full((4, 4), np.nan)
            run.motions["fused_gnss"] = [nan4] * len(run.motions["fused_gnss"])
            run.covs["fused_gnss"] = [None] * len(run.covs["fused_gnss"])
        run.alignment = _alignment_info(getattr(estimator, "alignment", None))
        run.online_scale = _online_scale_info(getattr(estimator, "online_scale", None), run.depth_scales,
                                              getattr(estimator, "online_scale_mode", None))
        yaw = getattr(estimator, "mount_yaw", None)
        if yaw is not None:
            snap = yaw.snapshot()
            run.mount_yaw = {"yaw_deg": float(np.degrees(snap.yaw)), "std_deg": float(np.degrees(snap.std)),
                             "updates": snap.updates, "rejected": snap.rejected}
        matcher.finish()
        run.unmatched_gt_depth = matcher.dropped_gts
        _set_child_to_camera(run, ctx)
        run.T_cb = np.asarray(ctx.T_cb, dtype=np.float64)
    run.samples = [samples[i] for i in sorted(samples)]
    if run.frames < 2:
        raise EvaluationError(f"bag {options.bag} gave {run.frames} frame(s) on {ctx.image_topic}: need at least 2")
    return run


def _gt_depth(msg: Any, ctx: BagContext, depth_msg_to_m: Any) -> np.ndarray:
    if not ctx.gt_is_cloud:
        return np.asarray(depth_msg_to_m(msg), dtype=np.float32)
    assert ctx.K is not None and ctx.size is not None
    cloud_frame = str(msg.header.frame_id).lstrip("/")
    t_cam_velo = ctx.tree.lookup(ctx.camera_frame, cloud_frame)
    return project_velodyne(pointcloud2_xyz(msg), t_cam_velo, ctx.K, ctx.size[0], ctx.size[1])


def _set_child_to_camera(run: EvalRun, ctx: BagContext) -> None:
    traj = run.gt_trajectory
    if not len(traj):
        return
    try:
        traj.T_child_cam = ctx.tree.lookup(traj.child_frame, ctx.camera_frame)
    except EvaluationError as err:
        run.warn(f"{err}; treating the ground-truth odometry as camera poses")


def _resize_like(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Bilinear resize of a prediction to the ground truth's (H, W) (monodepth2 resizes to the gt)."""
    pred = np.asarray(pred, dtype=np.float32)
    if pred.shape == gt.shape:
        return pred
    import cv2

    return cv2.resize(pred, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_LINEAR)
