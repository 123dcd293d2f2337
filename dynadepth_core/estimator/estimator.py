"""The estimator facade: IMU and images in, metric depth and fused odometry with covariance out.

One frame step (DESIGN.md section 2): wait until the IMU covers ``t_k+1 + offset`` (or time out)
-> depth net on frame k+1 -> pose net on (k, k+1) -> camera-centric EKF over the IMU samples of
[t_k, t_k+1] updated with the pose net (paper Sec. 3.2), v, g, biases carried recursively -> fused
``T_ck_ck1`` and covariance -> chained into ``odom -> base_link`` (REP 105) -> result.

Threading contract (the ROS node): ``feed_imu`` may be called from one thread while
``submit_image``/``poll``/``feed_image``/``flush`` run on another. ``feed_imu`` only appends to the
ring buffer (a lock held for microseconds) and never waits for the networks. The frame-processing
methods serialise on their own lock.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from threadpoolctl import ThreadpoolController

from dynadepth_core.ekf import EkfConfig
from dynadepth_core.estimator import filter_state as fs
from dynadepth_core.estimator.config import TRACKS_REL_SIGMA, EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorConfigError
from dynadepth_core.estimator.gnss import (
    GnssBuffer,
    GnssDeadReckoning,
    gnss_displacement,
    gnss_distance,
    speed_and_variance,
    speeds_at,
)
from dynadepth_core.estimator.inference import (
    ModelRunner,
    load_estimator_model,
    resolve_device,
    resolve_precision,
    set_model_input_size,
)
from dynadepth_core.estimator.innovation_noise import InnovationNoise
from dynadepth_core.estimator.intake import Frame, StreamIntake
from dynadepth_core.estimator.mount_yaw import MountYaw
from dynadepth_core.estimator.odometry import (
    OdometryChain,
    gravity_aligned_rotation,
    relative_to_body,
    twist_from_relative,
)
from dynadepth_core.estimator.online_scale import OnlineScale
from dynadepth_core.estimator.types import EstimatorFlags, EstimatorResult, EstimatorStats
from dynadepth_core.estimator.vi_init import AlignmentWindow, InitOutcome, refine_with_speeds
from dynadepth_core.geometry.so3_np import so3_exp as so3_exp_np
from dynadepth_core.geometry.so3_np import so3_log as so3_log_np
from dynadepth_core.geometry.so3_np import transform_inverse as transform_inverse_np
from dynadepth_core.geometry.tracks import (
    TrackOptions,
    track,
    tracking_gray,
    translation_from_tracks,
    with_translation_cov,
)
from dynadepth_core.geometry.undistort import CameraCalibration, scale_intrinsic_rows

_UNKNOWN_TWIST_VAR = 1e6  # a first frame has no twist: "unknown", but PD
_NO_INFO_VAR = 1e6  # variance of a measurement that carries no information
# visual_translation: tracks: the tracker's settings; the relative 1-sigmas of its translation along / sideways /
# up-down across the direction of travel are EstimatorConfig.tracks_rel_sigma (Estimator._tracks_opts)
_TRACKS = TrackOptions(depth_rel_sigma=TRACKS_REL_SIGMA[0], cross_rel_sigma=TRACKS_REL_SIGMA[1],
                       cross_y_rel_sigma=TRACKS_REL_SIGMA[2])
# the constraint's yaw perturbation of the shadow filters that measure how the fused motion depends on that yaw
# (Estimator._yaw_sensitivity): small enough that the second-order part (the forward component, ~0.04 m/rad per
# 2 mrad) vanishes, large against float64 rounding
_YAW_SHADOW_RAD = 1e-4
_GNSS_TIMEOUT_S = 1.0  # the GNSS-aided settings apply while the newest epoch is at most this old
_GNSS_REACQUIRE = 3  # speeds gated in a row before the next one is taken ungated


def _track_frame(img: torch.Tensor, prev_gray: np.ndarray | None,
                 ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """This frame's normalised grey image and, given the previous frame's, this frame's corners tracked
    into it (``geometry.tracks.track``: pixels here, pixels there). Needs no depth: it runs in the
    runner's second thread while the depth net runs (cv2 releases the GIL)."""
    gray = tracking_gray(img[0].float().cpu().numpy(), _TRACKS)
    return gray, None if prev_gray is None else track(gray, prev_gray, _TRACKS)


@dataclass
class _Vision:
    """One frame's network work (:meth:`Estimator._start_vision`): the preprocessed image, the depth net's
    output, the pose net's and the tracking's pending results (against ``prev``), the stage times [s]."""

    frame: Frame
    prev: _Previous | None
    img: torch.Tensor
    depth_t: torch.Tensor
    pose_result: Callable[[], Any] | None
    tracked: Callable[[], Any] | None
    preprocess_s: float
    depth_s: float


@dataclass
class _Previous:
    stamp_ns: int
    img: torch.Tensor
    gray: np.ndarray | None = None  # normalised grey of img (visual_translation: tracks), made once per frame


def _online_scale_mode(cfg: EstimatorConfig, meta: dict[str, Any]) -> str | None:
    """``online_scale`` resolved to ``"imu"``, ``"gnss"`` or None (off): ``auto`` is ``imu`` for a checkpoint
    trained with ``velocity_source: imu`` when the tracks and the alignment start are in use, off otherwise
    (``gnss`` only when asked for: on the shipped model's own world it costs a little, config docs)."""
    if cfg.online_scale != "auto":
        return None if cfg.online_scale == "off" else cfg.online_scale
    if cfg.visual_translation != "tracks" or cfg.vg_init != "alignment":
        return None
    source = ((meta.get("train_config") or {}).get("method") or {}).get("velocity_source")
    return "imu" if source == "imu" else None


def _trained_frame_stride(meta: dict[str, Any]) -> int:
    """``data.frame_stride`` of the checkpoint's training config (1 when absent or unreadable)."""
    data = (meta.get("train_config") or {}).get("data") or {}
    try:
        return max(int(data.get("frame_stride", 1)), 1)
    except (TypeError, ValueError):
        return 1


class Estimator:
    """Online metric depth + fused odometry (see module docstring and docs/ESTIMATOR.md).

    config: :class:`EstimatorConfig` (default: all defaults). model: a ready ``DynaDepthModel``
    (then ``config.checkpoint`` is ignored; ``config.input_size`` or the model's input size is used).
    """

    def __init__(self, config: EstimatorConfig | None = None, model: torch.nn.Module | None = None) -> None:
        self.config = config or EstimatorConfig()
        cfg = self.config
        self.device = resolve_device(cfg.device)
        dtype = resolve_precision(cfg.precision, self.device)
        if model is None:
            model, input_size, self.meta = load_estimator_model(cfg, self.device)
        else:
            size = cfg.input_size or getattr(model, "input_size", None)
            if size is None:
                raise EstimatorConfigError("set input_size (H, W): the given model does not declare one")
            input_size, self.meta = (int(size[0]), int(size[1])), {"checkpoint": "<in-memory model>"}
            set_model_input_size(model, input_size)
        self.input_size: tuple[int, int] = input_size
        stride = _trained_frame_stride(self.meta)
        if stride > 1 and cfg.visual_translation == "pose_net":
            warnings.warn(
                f"{self.meta.get('checkpoint')} was trained on triplets {stride} frames apart (data.frame_stride "
                f"{stride}): its pose net predicts the motion over {stride} frames, not one; use "
                "visual_translation: tracks (the default) with it", UserWarning, stacklevel=2)
        self.runner = ModelRunner(
            model, input_size, self.device, dtype, cfg.channels_last, cfg.backend, cfg.parallel_nets
        )
        self._T_cb_np = cfg.T_cb.copy()
        # Odometry is of base_link: motion of the IMU moved to base_link with T_c_base = T_cb T_imu_base.
        self._T_c_base = self._T_cb_np @ transform_inverse_np(cfg.T_base_imu)
        self._T_base_c = transform_inverse_np(self._T_c_base)
        # shadow filters for the yaw's consider terms: key -> (shadow state, the main state it runs beside)
        self._shadows: dict[str, tuple[fs.CarriedState, fs.CarriedState]] = {}
        # per-axis calibration of the pose net's covariance (pose_var_scale) as factors on its std
        self._pose_std_scale = np.sqrt(np.asarray(cfg.pose_var_scale, dtype=np.float64))
        self._translation_from_tracks = False  # this frame's measured translation came from tracks
        # the tracker's settings with this config's relative 1-sigmas (along, sideways, vertical) of its translation
        along, side, vertical = cfg.tracks_rel_sigma
        self._tracks_opts = dataclasses.replace(_TRACKS, depth_rel_sigma=along, cross_rel_sigma=side,
                                                cross_y_rel_sigma=vertical)
        # ... and its online, innovation-matched per-axis factors (innovation_noise; kept over resets:
        # they describe the net on this rig, not the filter's state)
        self.pose_noise: InnovationNoise | None = (
            InnovationNoise(cfg.pose_noise_window, cfg.pose_noise_warmup, settle=cfg.pose_noise_settle)
            if cfg.pose_noise_adapt else None)
        self._T_cb_t = torch.from_numpy(self._T_cb_np.copy())
        self._blas = ThreadpoolController()
        self._ekf_config = EkfConfig()
        # the runtime filter's IMU noise: the sensor's, plus the unmodelled acceleration (config docs)
        self._filter_noise = dataclasses.replace(
            cfg.imu_noise, accel_noise=float(np.hypot(cfg.imu_noise.accel_noise, cfg.unmodelled_accel))
        )
        gnss_accel = cfg.unmodelled_accel if cfg.gnss_unmodelled_accel is None else cfg.gnss_unmodelled_accel
        self._gnss_noise = dataclasses.replace(
            cfg.imu_noise, accel_noise=float(np.hypot(cfg.imu_noise.accel_noise, gnss_accel))
        )
        self._gnss_scale_std = cfg.pose_scale_std if cfg.gnss_pose_scale_std is None else cfg.gnss_pose_scale_std
        self._gnss_nis_gate = cfg.nis_gate if cfg.gnss_nis_gate is None else cfg.gnss_nis_gate
        self._R_base_b = cfg.T_base_imu[:3, :3].copy()
        # the constraint's direction of travel, learned from the tracks (nonholonomic_yaw_estimate; kept over
        # resets: it describes the vehicle, not the filter's state)
        self.mount_yaw: MountYaw | None = (
            MountYaw(cfg.nonholonomic_yaw_std, cfg.nonholonomic_yaw_walk) if cfg.nonholonomic_yaw_estimate else None)
        self._gnss = GnssBuffer()
        self._gnss_gated_run = 0
        self._vio_state: fs.CarriedState | None = None  # camera + IMU only, beside the GNSS-aided filter
        self._gnss_dr: GnssDeadReckoning | None = None  # GNSS dead reckoning (a baseline, never fused)
        self._p0 = fs.initial_state(np.zeros(3), np.zeros(3), cfg.p0_vel_var, cfg.p0_grav_var,
                                    cfg.p0_bias_gyro_var, cfg.p0_bias_accel_var)
        # vg_init="alignment": the first ~1 s of IMU-covered pairs start the filter (vi_init).
        self._align = AlignmentWindow(
            self._T_cb_np, cfg.imu_noise, cfg.align_window_s, cfg.align_max_window_s, cfg.align_fix_scale,
            cfg.align_min_condition, cfg.p0_bias_gyro_var, cfg.p0_bias_accel_var,
            smooth_min_intervals=cfg.align_smooth_min_intervals,
        )
        self.alignment: InitOutcome | None = None  # the last successful initialisation (diagnostics)
        # online_scale: the depth net's scale on this drive from the IMU (online_scale.py); None when off
        self.online_scale: OnlineScale | None = None
        self.online_scale_mode = _online_scale_mode(cfg, self.meta)
        if self.online_scale_mode is not None:
            self.online_scale = OnlineScale(
                self._T_cb_np, cfg.imu_noise, window_s=cfg.online_scale_window_s,
                solve_every=cfg.online_scale_every, min_condition=cfg.online_scale_min_condition,
                max_window_std=cfg.online_scale_max_window_std, walk_per_sqrt_s=cfg.online_scale_walk,
                apply_std=cfg.online_scale_apply_std)
        self._raw_vis: tuple[np.ndarray, np.ndarray] | None = None  # this pair's unscaled tracks T_vis, cov
        self._dr_state: fs.CarriedState | None = None  # IMU-only dead reckoning (a baseline, never fused)
        self._process_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._stats = EstimatorStats()
        self._intake = StreamIntake(cfg, self._stats, self._stats_lock)
        self._buffer = self._intake.buffer
        self._odom = OdometryChain()
        self._prev: _Previous | None = None
        self._ahead: _Vision | None = None  # networks run ahead of the frame's IMU coverage (prepare)
        self._state: fs.CarriedState | None = None
        self._reset_flag: str | None = None

    def warm_up(self) -> str | None:
        """One depth + pose pass on a black frame so the first real frame is not slowed by lazy init.

        Filter, odometry and counters are untouched (two preprocess calls keep the runner's buffer
        parity). Returns None, or why it was skipped (a failure only costs first-frame latency).
        """
        try:
            runner = self.runner
            blank = np.zeros((runner.height, runner.width, 3), np.uint8)
            img_a, img_b = runner.preprocess(blank), runner.preprocess(blank)
            runner.depth(img_b, 0.6)
            h, w = runner.height, runner.width
            K = np.array([[0.6 * w, 0.0, 0.5 * w], [0.0, 0.6 * w, 0.5 * h], [0.0, 0.0, 1.0]])
            runner.pose(img_a, img_b, with_vg=True, rotation=(K, np.eye(3)) if runner.pose_derotate else None)
        except Exception as err:  # any backend failure: report, never stop the caller
            return f"inference warm-up skipped: {type(err).__name__}: {err}"
        return None

    # ----------------------------------------------------------------------------------- inputs
    @property
    def precision(self) -> str:
        """The inference path in use: ``fp32`` | ``bf16`` | ``fp16``."""
        return self.runner.precision_name

    @property
    def inference_info(self) -> dict[str, object]:
        """The inference path in use (device, precision, backend and why, parallel nets, input size)."""
        runner = self.runner
        return {"device": str(self.device), "precision": self.precision, "backend": runner.backend,
                "backend_note": runner.backend_note, "parallel_nets": runner.parallel,
                "input_size": list(self.input_size)}

    @property
    def stats(self) -> EstimatorStats:
        """A snapshot copy of the diagnostics counters."""
        with self._stats_lock:
            snap = dataclasses.replace(self._stats)
        snap.imu_overflow = self._buffer.overflow
        if self.online_scale is not None:
            online = self.online_scale.snapshot()
            snap.depth_scale, snap.depth_scale_estimate, snap.depth_scale_rel_std = (
                online.scale, online.estimate, online.rel_std)
            snap.depth_scale_windows, snap.depth_scale_windows_rejected = online.windows_used, online.windows_rejected
        if self.mount_yaw is not None:
            yaw = self.mount_yaw.snapshot()
            snap.mount_yaw_deg, snap.mount_yaw_std_deg = float(np.degrees(yaw.yaw)), float(np.degrees(yaw.std))
            snap.mount_yaw_updates, snap.mount_yaw_rejected = yaw.updates, yaw.rejected
        return snap

    @property
    def pending_frames(self) -> int:
        """Frames queued and not processed yet (waiting for IMU coverage)."""
        return self._intake.pending

    def feed_imu(self, stamp_ns: int, gyro: np.ndarray, accel: np.ndarray) -> None:
        """Buffer one IMU sample: stamp int ns (IMU clock), gyro (3,) rad/s, accel (3,) m/s^2 (IMU frame).

        Non-finite, duplicate and out-of-order samples are dropped and counted (``stats``); a jump
        back by more than ``backwards_jump_s`` (either stream, camera clock) clears the buffer and
        requests a reset. Never blocks behind inference.
        """
        self._intake.push_imu(stamp_ns, gyro, accel)

    def feed_gnss(self, stamp_ns: int, v_enu: np.ndarray, var: np.ndarray | None = None) -> bool:
        """Buffer one GNSS velocity epoch: stamp int ns (receiver clock, ``t_gnss = t_cam +
        gnss_time_offset_ns``), v_enu (3,) m/s in the receiver's level frame, var (3,) (m/s)^2 per axis
        (None/NaN: unknown, ``gnss_var_floor`` is used). Only the speed ``|v|`` is used, so the frame's
        heading does not matter. A non-finite or out-of-order message is dropped and counted
        (``stats.gnss_rejected``); returns whether it was kept. Any thread; never blocks.
        """
        cov = np.full(3, np.nan) if var is None else var
        t_cam = int(stamp_ns) - self.config.gnss_time_offset_ns
        newest = self._gnss.newest_stamp()
        if newest is not None and (newest - t_cam) * 1e-9 > self.config.backwards_jump_s:
            self._gnss.clear()  # a time jump (bag loop, clock reset): start over, like the other streams
        why = self._gnss.push(t_cam, v_enu, cov)
        with self._stats_lock:
            self._stats.gnss_in += 1
            self._stats.gnss_rejected += int(why is not None)
        return why is None

    def submit_image(self, stamp_ns: int, image: np.ndarray, K: np.ndarray | CameraCalibration) -> None:
        """Queue one frame without running the networks (cheap; pair with :meth:`poll`).

        stamp int ns (camera clock); image (H, W, 3) uint8 RGB (kept by reference until processed:
        do not modify it); K (3, 3) intrinsics of a pinhole ``image``, or the camera's
        :class:`CameraCalibration` (a distorted image is undistorted first, results then carry the
        pinhole K: :mod:`.intake`). A duplicate or out-of-order stamp is
        dropped (counted); beyond ``max_pending_frames`` waiting frames the oldest is dropped.
        """
        self._intake.push_image(stamp_ns, image, K)

    def feed_image(
        self, stamp_ns: int, image: np.ndarray, K: np.ndarray | CameraCalibration, now_ns: int | None = None
    ) -> list[EstimatorResult]:
        """:meth:`submit_image` then :meth:`poll`: the results of every frame that became ready.

        Usually the list holds this frame's result, or is empty while the frame waits for IMU
        coverage (its result then comes from a later ``poll``/``feed_image``/``flush``).
        """
        self.submit_image(stamp_ns, image, K)
        return self.poll(now_ns)

    def has_ready_frame(self, now_ns: int | None = None) -> bool:
        """True when :meth:`poll` would process a frame now (cheap: no networks)."""
        frame = self._intake.peek()
        return frame is not None and self._intake.readiness(frame, now_ns, self._prev is None) is not None

    def prepare(self, now_ns: int | None = None) -> bool:
        """Run the networks on the oldest pending frame while it waits for IMU coverage; True when they ran.

        A live node calls this when :meth:`poll` returned nothing: it works on the newest image, whose
        IMU coverage (the first sample after its stamp) is still on its way, and the depth net (the
        largest cost) needs no IMU. The depth net, the tracking and the pose net run now (the pose net
        again later if it needs the gyro's rotation, ``pose_derotate``, or the filter's start from the
        nets, or if a reset changed the previous frame meanwhile); :meth:`poll` then has only the filter
        left. The result is the one ``poll`` alone would give (the same networks on the same inputs).
        A frame prepared and then dropped costs its networks for nothing.
        """
        with self._process_lock:
            frame = self._intake.peek()
            if frame is None or (self._ahead is not None and self._ahead.frame is frame):
                return False
            if self._intake.readiness(frame, now_ns, self._prev is None) is not None:
                return False  # ready now: poll runs it
            # a derotated pose net needs the gyro's rotation over the interval: it runs in poll
            self._ahead = self._start_vision(frame, self._prev, False, None, pose=not self.runner.pose_derotate)
            return True

    def poll(self, now_ns: int | None = None) -> list[EstimatorResult]:
        """Process every pending frame that is ready, oldest first; returns their results.

        A frame is ready when the IMU covers ``t + offset`` (fused), when IMU is absent (no sample
        newer than ``t + offset - imu_absent_s``; vision-only at once), or when the stream time
        ``max(now_ns, newest image stamp, newest IMU stamp - offset)`` passed ``t +
        frame_wait_timeout_s`` (vision-only, ``flags.imu_timeout``). ``now_ns`` (camera clock, e.g. the
        node's ROS time) lets a live node time out without new messages.
        """
        results: list[EstimatorResult] = []
        with self._process_lock:
            while True:
                self._apply_reset_request()
                frame = self._intake.peek()
                if frame is None:
                    break
                mode = self._intake.readiness(frame, now_ns, self._prev is None)
                if mode is None:
                    break
                if not self._intake.pop(frame):
                    continue  # cleared by a time jump meanwhile
                results.append(self._process(frame, use_imu=mode == "imu"))
        return results

    def flush(self) -> list[EstimatorResult]:
        """Process every pending frame now (end of stream), fusing IMU where it covers the frame."""
        results: list[EstimatorResult] = []
        with self._process_lock:
            self._apply_reset_request()
            for frame in self._intake.take_all():
                covered = self._buffer.covers(frame.stamp_ns + self.config.time_offset_ns)
                res = self._process(frame, use_imu=covered)
                res.flags.flushed = True
                results.append(res)
        return results

    def reset(self, reason: str, odometry: bool = False) -> None:
        """Restart the filter now: clear the IMU buffer, pending frames and carried state.

        The odometry pose continues (REP 105: ``odom`` is continuous) unless ``odometry=True``,
        which restarts it at the origin. The next result carries ``flags.reset`` and ``reason``.
        """
        with self._process_lock:
            self._do_reset(reason, odometry)

    # --------------------------------------------------------------------------------- internals
    def _apply_reset_request(self) -> None:
        reason = self._intake.take_reset_request()
        if reason is not None:
            self._do_reset(reason, odometry=False, keep_pending=True)

    def _do_reset(self, reason: str, odometry: bool, keep_pending: bool = False) -> None:
        if not keep_pending:
            self._intake.clear()
            self._ahead = None
        self._prev = None
        self._state = None
        self._dr_state = None
        self._vio_state = None
        self._gnss_dr = None
        self._gnss_gated_run = 0
        if not keep_pending:
            self._gnss.clear()
        self._align.clear()
        if self.online_scale is not None:  # the estimate describes the net on this drive: it is kept
            self.online_scale.break_chain()
        self._shadows.clear()
        if odometry:
            self._odom = OdometryChain()
        self._reset_flag = reason
        with self._stats_lock:
            self._stats.resets += 1
            self._stats.last_reset_reason = reason

    def _process(self, frame: Frame, use_imu: bool) -> EstimatorResult:
        cfg = self.config
        flags = EstimatorFlags()
        prev = self._prev
        bridged = False  # a long frame gap that the IMU covers without gaps (e.g. frames dropped as stale)
        if prev is not None and (frame.stamp_ns - prev.stamp_ns) * 1e-9 > cfg.long_gap_s:
            gap = (frame.stamp_ns - prev.stamp_ns) * 1e-9
            window = self._buffer.window(prev.stamp_ns + cfg.time_offset_ns, frame.stamp_ns + cfg.time_offset_ns)
            if use_imu and self._state is not None and window is not None and window.max_gap_s <= cfg.max_imu_gap_s:
                bridged = True
            else:
                reason = f"gap of {gap:.2f} s between frames > long_gap_s={cfg.long_gap_s}"
                self._do_reset(reason, False, keep_pending=True)
                prev = None
        if self._reset_flag is not None:
            flags.reset, flags.reset_reason, self._reset_flag = True, self._reset_flag, None
        timing: dict[str, float] = {}
        need_vg = prev is not None and self._state is None and use_imu and cfg.vg_init == "nets"
        rotation = self._pose_rotation(prev.stamp_ns, frame) if prev is not None and self.runner.pose_derotate else None
        vision, self._ahead = self._ahead, None
        if vision is None or vision.frame is not frame:
            vision = self._start_vision(frame, prev, need_vg, rotation)
        else:  # the networks ran while the frame waited for IMU coverage (prepare): keep what still holds
            if vision.prev is not prev:  # a reset in between: the pair's work was against another frame
                vision.pose_result = vision.tracked = None
            if prev is not None and (vision.pose_result is None or need_vg or rotation is not None):
                vision.pose_result = self.runner.pose_async(prev.img, vision.img, with_vg=need_vg, rotation=rotation)
            if vision.tracked is None and cfg.visual_translation == "tracks" and isinstance(vision.img, torch.Tensor):
                vision.tracked = self.runner.run_async(_track_frame, vision.img, None if prev is None else prev.gray)
            timing["nets_ahead"] = vision.depth_s
            with self._stats_lock:
                self._stats.frames_nets_ahead += 1
        img, depth_t, pose_result, tracked = vision.img, vision.depth_t, vision.pose_result, vision.tracked
        t1 = time.perf_counter()  # the depth net is done: what follows waits for the pose net and the tracks
        gray, uv = tracked() if tracked is not None else (None, None)
        depth_net: np.ndarray | None = None  # the depth at the network's size, numpy (made once, if the tracks need it)
        if prev is None or pose_result is None:
            t2 = t_filter = time.perf_counter()
            result = self._first_frame(frame, flags)
        else:
            phi, trans, cov_vis, vg = pose_result()
            if bridged:
                # The pose net was trained on consecutive frames: over a long bridged gap its output is
                # not trusted (zero information), the IMU prior carries the motion.
                phi, trans, cov_vis = np.zeros(3), np.zeros(3), np.eye(6) * _NO_INFO_VAR
            elif not (np.isfinite(phi).all() and np.isfinite(trans).all() and np.isfinite(cov_vis).all()):
                # A broken pose-net output must not poison the odometry: a zero-information
                # measurement (the EKF then keeps its IMU prior; vision-only gives a standstill).
                phi, trans, cov_vis = np.zeros(3), np.zeros(3), np.eye(6) * _NO_INFO_VAR
                flags.bad_measurement = True
            if vg is not None and not (np.isfinite(vg[0]).all() and np.isfinite(vg[1]).all()):
                vg = None
            t2 = t_filter = time.perf_counter()
            T_net = np.eye(4)
            T_net[:3, :3] = so3_exp_np(phi)
            T_net[:3, 3] = trans
            T_vis, cov_net = T_net, cov_vis
            self._translation_from_tracks = False
            self._raw_vis = None
            if cfg.visual_translation == "tracks" and not bridged and not flags.bad_measurement:
                if isinstance(depth_t, torch.Tensor):
                    depth_net = self.runner.depth_to_numpy(depth_t, None, cfg.max_output_depth_m)
                trans, cov_vis = self._tracks_translation(prev, uv, depth_net, frame, trans, cov_vis)
                if self._translation_from_tracks:
                    T_vis = T_net.copy()
                    T_vis[:3, 3] = trans
                    T_vis, trans, cov_vis = self._apply_online_scale(T_vis, cov_vis)
                t_filter = time.perf_counter()
                timing["tracks"] = t_filter - t2
            dt_s = (frame.stamp_ns - prev.stamp_ns) * 1e-9
            # numpy's BLAS on one thread: the filter's and the alignment's matrices are small, and
            # OpenBLAS threads spinning beside the networks' OpenMP threads made them 2-3x slower
            with self._blas.limit(limits=1, user_api="blas"):
                result = self._pair(frame, flags, dt_s, T_vis, phi, trans, cov_vis, vg, use_imu)
            result.T_ck_ck1_pose_net, result.cov_ck_ck1_pose_net = T_net, cov_net
        imu_ekf = time.perf_counter() - t_filter
        timing["preprocess"], timing["nets"] = vision.preprocess_s, vision.depth_s + t2 - t1
        timing["imu_ekf"] = imu_ekf
        t3 = time.perf_counter()
        out_size = frame.image.shape[:2] if cfg.depth_at_input_resolution else None
        if self.online_scale is not None:
            result.depth_scale = self.online_scale.scale
        if result.depth_scale != 1.0:  # the measured scale of the net on this drive (online_scale.py)
            # one conversion without the cap: the cap applies to the scaled depth, not to the net's
            result.depth = self.runner.depth_to_numpy(depth_t, out_size, None) * np.float32(result.depth_scale)
            if cfg.max_output_depth_m is not None:
                result.depth[result.depth > cfg.max_output_depth_m] = np.nan
        elif depth_net is not None and (out_size is None or tuple(out_size) == self.input_size):
            result.depth = depth_net  # the tracks' conversion is already the published one
        else:
            result.depth = self.runner.depth_to_numpy(depth_t, out_size, cfg.max_output_depth_m)
        result.K = frame.K.copy() if cfg.depth_at_input_resolution else self._scaled_K(frame)
        self._prev = _Previous(frame.stamp_ns, img, gray)
        t4 = time.perf_counter()
        timing["postprocess"] = t4 - t3
        result.timing_s = timing
        result.latency_s = t4 - frame.t_in
        self._account(result)
        return result

    def _start_vision(
        self, frame: Frame, prev: _Previous | None, need_vg: bool, rotation: tuple[np.ndarray, np.ndarray] | None,
        pose: bool = True,
    ) -> _Vision:
        """Preprocess ``frame``; start the pose net (unless ``pose`` is False) and the tracking against ``prev``
        (in the runner's second thread, beside the depth net, with ``parallel_nets``); run the depth net;
        return them all."""
        cfg = self.config
        t0 = time.perf_counter()
        img = self.runner.preprocess(frame.image)
        t1 = time.perf_counter()
        pose_result = None
        if prev is not None and pose:  # the pose net may run beside the depth net (parallel_nets)
            pose_result = self.runner.pose_async(prev.img, img, with_vg=need_vg, rotation=rotation)
        tracked = None  # visual_translation: tracks: grey + tracking need no depth, so they run beside the depth net
        if cfg.visual_translation == "tracks" and isinstance(img, torch.Tensor):
            tracked = self.runner.run_async(_track_frame, img, None if prev is None else prev.gray)
        depth_t = self.runner.depth(img, float(frame.K[0, 0]) / frame.image.shape[1])
        return _Vision(frame, prev, img, depth_t, pose_result, tracked, t1 - t0, time.perf_counter() - t1)

    def _pose_rotation(self, t0_cam_ns: int, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """``(K at the input size, R_{c_prev c_frame})`` for a ``pose_derotate`` pose net: the gyro's rotation
        over the interval (current bias estimate) in camera axes, the identity where the IMU does not cover
        it (the net then sees the turned pair it was not trained on; the filter's IMU-gap handling applies)."""
        R = self._gyro_rotation_c(t0_cam_ns, frame)
        return self._scaled_K(frame), np.eye(3) if R is None else R

    def _gyro_rotation_c(self, t0_cam_ns: int, frame: Frame) -> np.ndarray | None:
        """The gyro's ``R_{c_prev c_frame}`` (current bias estimate), None where the IMU does not cover it."""
        cfg = self.config
        t0, t1 = t0_cam_ns + cfg.time_offset_ns, frame.stamp_ns + cfg.time_offset_ns
        window = self._buffer.window(t0, t1) if t1 > t0 else None
        if window is None or window.max_gap_s > cfg.max_imu_gap_s:
            return None
        bias = self._state.bias_gyro if self._state is not None else None
        R_cb = self._T_cb_np[:3, :3]
        return R_cb @ window.rotation(t0, t1, bias) @ R_cb.T

    def _tracks_translation(
        self, prev: _Previous, uv: tuple[np.ndarray, np.ndarray] | None, depth: np.ndarray | None, frame: Frame,
        trans: np.ndarray, cov_vis: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``visual_translation: tracks``: the pair's translation (and its covariance block) from this
        frame's corners tracked into the previous frame (``uv``, :func:`_track_frame`), lifted with this
        frame's depth (network size) and turned by the gyro's rotation; the pose net's where that is not
        possible (no IMU cover, no depth, no tracks). Counted in the stats."""
        R = self._gyro_rotation_c(prev.stamp_ns, frame)
        est = None
        if R is not None and uv is not None and depth is not None:
            est = translation_from_tracks(uv[0], uv[1], depth, self._scaled_K(frame), R, "b", trans,
                                         self._tracks_opts)
        with self._stats_lock:
            if est is None:
                self._stats.tracks_fallbacks += 1
                return trans, cov_vis
            self._stats.tracks_used += 1
        self._translation_from_tracks = True
        return est.t, with_translation_cov(cov_vis, est.cov)

    def _feed_online_scale(self, window: Any, t0_imu: int, t1_imu: int, state: fs.CarriedState, gnss_on: bool,
                           dt_s: float) -> None:
        """This fused pair into ``online_scale``: the net's own tracks translation with the IMU window
        (``imu``: alignment windows, with the biases the fused step ended with) or with the distance the GNSS
        speed integrates to (``gnss``, while GNSS arrives). A pair without tracks breaks the chain."""
        assert self.online_scale is not None and self._prev is not None
        if self._raw_vis is None:  # the windows need consecutive tracked intervals
            self.online_scale.break_chain()
            return
        raw_T, raw_cov = self._raw_vis
        if self.online_scale_mode == "imu":
            self.online_scale.add(window.stamps_ns, window.gyro, window.accel, t0_imu, t1_imu, raw_T,
                                  self._measurement_cov(raw_cov, raw_T[:3, 3], adapt=False),
                                  state.bias_gyro, state.bias_accel)
            return
        if not gnss_on:
            return
        t0, t1 = self._prev.stamp_ns, t1_imu - self.config.time_offset_ns  # camera clock, as the GNSS buffer
        dist = gnss_distance(self._gnss.in_interval(t0, t1), self._gnss.at_or_before(t0), t0, t1,
                             self.config.gnss_var_floor)
        if dist is not None and dist[0] >= self.config.gnss_min_speed_m_s * dt_s:
            self.online_scale.add_distance(t1, dt_s, dist[0], dist[1], float(np.linalg.norm(raw_T[:3, 3])))

    def _apply_online_scale(self, T_vis: np.ndarray, cov_vis: np.ndarray,
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The tracks' ``T_vis`` (4, 4) and covariance (6, 6) with the online scale applied (the
        translation times ``s``, its block times ``s^2``); keeps the net's own pair for the scale's
        next window (``_raw_vis``)."""
        if self.online_scale is None:
            return T_vis, T_vis[:3, 3], cov_vis
        self._raw_vis = (T_vis, cov_vis)  # fresh arrays of this pair, not written afterwards
        s = self.online_scale.scale
        if s == 1.0:
            return T_vis, T_vis[:3, 3], cov_vis
        T_out, cov_out = T_vis.copy(), np.array(cov_vis, dtype=np.float64, copy=True)
        T_out[:3, 3] *= s
        cov_out[3:, :] *= s
        cov_out[:, 3:] *= s
        return T_out, T_out[:3, 3].copy(), cov_out

    def _scaled_K(self, frame: Frame) -> np.ndarray:
        """The frame's K for the network-size image it was resized to (``cv2.resize``: pixel centres,
        so the principal point moves by half a pixel, ``c' = (c + 0.5) s - 0.5``)."""
        h0, w0 = frame.image.shape[:2]
        return scale_intrinsic_rows(frame.K, self.input_size[1] / w0, self.input_size[0] / h0)

    def _first_frame(self, frame: Frame, flags: EstimatorFlags) -> EstimatorResult:
        """No pair yet: depth only; start the odometry (gravity-aligned from the accelerometer if any)."""
        flags.first_frame = True
        flags.vision_only = True
        if not self._odom.started:
            R_ob = None
            if self.config.gravity_align_odom:
                t = frame.stamp_ns + self.config.time_offset_ns
                acc = self._buffer.mean_accel(t - 100_000_000, t)
                R_ob = gravity_aligned_rotation(self.config.T_base_imu[:3, :3] @ acc) if acc is not None else None
            self._odom.start(R_ob)
        eye6 = np.eye(6)
        return EstimatorResult(
            stamp_ns=frame.stamp_ns, depth=np.empty((0, 0), np.float32), K=frame.K,
            T_ck_ck1=np.eye(4), cov_ck_ck1=eye6 * self._odom.initial_cov,
            T_odom_base=self._odom.T_odom_base.copy(), cov_pose=self._odom.cov_pose.copy(),
            twist=np.zeros(6), cov_twist=eye6 * _UNKNOWN_TWIST_VAR, flags=flags,
        )

    def _pair(
        self, frame: Frame, flags: EstimatorFlags, dt_s: float, T_vis: np.ndarray, phi: np.ndarray,
        trans: np.ndarray, cov_vis: np.ndarray, vg: tuple[np.ndarray, np.ndarray] | None, use_imu: bool,
    ) -> EstimatorResult:
        cfg = self.config
        assert self._prev is not None
        t0_imu = self._prev.stamp_ns + cfg.time_offset_ns
        t1_imu = frame.stamp_ns + cfg.time_offset_ns
        fused: fs.FusedStep | None = None
        aid: fs.Aiding | None = None
        T_dr, cov_dr = np.full((4, 4), np.nan), np.full((6, 6), np.nan)
        T_vio, cov_vio = np.full((4, 4), np.nan), np.full((6, 6), np.nan)
        T_gnss, cov_gnss = np.full((4, 4), np.nan), np.full((6, 6), np.nan)
        gnss_nis = float("nan")
        yaw_sens: np.ndarray | None = None  # d(fused translation)/d(constraint yaw), camera axes (consider term)
        T_init, cov_init = T_vis, cov_vis
        if use_imu:
            window = self._buffer.window(t0_imu, t1_imu)
            if window is None or window.max_gap_s > cfg.max_imu_gap_s:
                flags.imu_gap = True
                if self.online_scale is not None:
                    self.online_scale.break_chain()
                with self._stats_lock:
                    self._stats.imu_gaps += 1
            elif self._state is None and cfg.vg_init == "alignment":
                # Not started yet: collect the pair for the alignment; the pose net alone meanwhile.
                flags.initialising = True
                outcome = self._align.add(window.stamps_ns, window.gyro, window.accel, t0_imu, t1_imu, T_vis,
                                          self._measurement_cov(cov_vis, trans))
                T_init, cov_init = self._gyro_rotation(T_vis, cov_vis)
                if not (np.isfinite(T_init).all() and np.isfinite(cov_init).all()):  # absurd gyro samples
                    T_init, cov_init = T_vis, cov_vis
                elif self._align.newest_translation is not None:
                    # the window so far smoothed through the IMU (``align_smooth_min_intervals``); the tracks'
                    # covariance is kept: an upper bound (the solve's own, without its v-g cross term, made
                    # the vertical axis overconfident: 0.31-0.34 of intervals within 1 sigma on validation)
                    T_init = T_init.copy()
                    T_init[:3, 3] = self._align.newest_translation
                if outcome is not None:  # the state at this frame: the filter runs from the next pair
                    self.alignment = outcome
                    self._state = outcome.state
                    if self.online_scale is not None and self.online_scale_mode == "imu" \
                            and self._translation_from_tracks:
                        was_applied = self.online_scale.applied
                        self.online_scale.seed(outcome, self.online_scale.scale)
                        if not was_applied and self.online_scale.applied and outcome.free is not None:
                            # the window's translations were the net's: start from its free-scale solve
                            self._state = self._align.start_state(outcome.free, outcome.delta_R)
                    self._filter_started()
                    if cfg.baselines:
                        self._dr_state = outcome.state
                        self._vio_state = outcome.state
                    refined = self._refine_start_with_gnss(outcome)
                    if refined is not None:  # the GNSS-aided filter starts from it (the IMU-only baseline not)
                        self._state = refined
                        if cfg.baselines:
                            self._gnss_dr = self._gnss_baseline_from_window(outcome, refined)
            else:
                if self._state is None:
                    self._state = self._init_state(vg, window.accel)
                    self._filter_started()
                    self._dr_state = self._state if cfg.baselines else None
                if self._vio_state is None and cfg.baselines:
                    self._vio_state = self._state
                newest = self._gnss.at_or_before(frame.stamp_ns) if cfg.use_gnss else None
                gnss_on = newest is not None and (frame.stamp_ns - newest.stamp_ns) * 1e-9 <= _GNSS_TIMEOUT_S
                aid = self._aiding(self._prev.stamp_ns, frame.stamp_ns) if gnss_on else self._vehicle_aiding()
                if gnss_on and self._gnss_dr is None and cfg.baselines:
                    self._start_gnss_dead_reckoning(self._prev.stamp_ns)
                noise, scale_std, gate = (self._gnss_noise, self._gnss_scale_std, self._gnss_nis_gate) if gnss_on \
                    else (self._filter_noise, cfg.pose_scale_std, cfg.nis_gate)
                R_net = self._measurement_cov(cov_vis, trans, scale_std, adapt=False)
                R_used = self._adapted(R_net)
                fused = fs.fuse_step(self._state, window.stamps_ns, window.gyro, window.accel, t0_imu, t1_imu,
                                     self._T_cb_np, phi, trans, R_used,
                                     noise, self._ekf_config, cfg.ekf_backend, gate, aid)
                yaw_sens = self._yaw_sensitivity("main", self._state, fused, window, t0_imu, t1_imu, phi, trans,
                                                 R_used, noise, aid)
                if self.online_scale is not None:
                    self._feed_online_scale(window, t0_imu, t1_imu, fused.next_state, gnss_on, dt_s)
                if self.pose_noise is not None:  # the filter's own innovation (skipped when non-finite)
                    self.pose_noise.update(fused.innovation, np.diag(R_net))
                    std_scale = tuple(float(x) for x in np.sqrt(self.pose_noise.factors()))
                    with self._stats_lock:
                        self._stats.pose_noise_std_scale = std_scale
                if aid is not None and aid.speed is not None:
                    flags.gnss_aided, flags.gnss_gated = fused.speed_accepted, not fused.speed_accepted
                    # a gate must not lock the filter out: after _GNSS_REACQUIRE rejections in a row the
                    # next speed is taken ungated (the filter's velocity is the outlier then)
                    self._gnss_gated_run = 0 if fused.speed_accepted else self._gnss_gated_run + 1
                    gnss_nis = fused.speed_nis
                    with self._stats_lock:
                        self._stats.gnss_updates += int(fused.speed_accepted)
                        self._stats.gnss_gated += int(not fused.speed_accepted)
                if cfg.baselines and gnss_on and self._vio_state is not None:  # camera + IMU beside the GNSS one
                    trans_v, cov_v = trans, cov_vis
                    if self.online_scale_mode == "gnss" and self._raw_vis is not None:  # no GNSS in this one
                        trans_v, cov_v = self._raw_vis[0][:3, 3], self._raw_vis[1]
                    vio_aid = self._vehicle_aiding()  # a car's no-side-slip term needs no GNSS
                    R_vio = self._measurement_cov(cov_v, trans_v)
                    vio = fs.fuse_step(self._vio_state, window.stamps_ns, window.gyro, window.accel, t0_imu, t1_imu,
                                       self._T_cb_np, phi, trans_v, R_vio,
                                       self._filter_noise, self._ekf_config, cfg.ekf_backend, cfg.nis_gate, vio_aid)
                    vio_sens = self._yaw_sensitivity("vio", self._vio_state, vio, window, t0_imu, t1_imu, phi,
                                                     trans_v, R_vio, self._filter_noise, vio_aid)
                    self._vio_state = vio.next_state
                    T_vio, cov_vio = vio.T_ck_ck1, self._yaw_considered(vio.cov_ck_ck1, vio_sens)
                elif cfg.baselines:
                    self._vio_state = fused.next_state
                if self.mount_yaw is not None and aid is not None and aid.R_base_b is not None:
                    self._learn_mount_yaw(T_vis, cov_vis, fused.T_ck_ck1, dt_s)
                if self._dr_state is not None:
                    dead = fs.fuse_step(self._dr_state, window.stamps_ns, window.gyro, window.accel, t0_imu, t1_imu,
                                        self._T_cb_np, None, None, None, cfg.imu_noise, self._ekf_config)
                    self._dr_state = dead.next_state
                    T_dr, cov_dr = dead.T_ck_ck1, dead.cov_ck_ck1
                    if self._gnss_dr is not None:
                        step = self._gnss_dr.step(self._prev.stamp_ns, frame.stamp_ns,
                                                  self._gnss.in_interval(self._prev.stamp_ns, frame.stamp_ns),
                                                  self._gnss.at_or_before(self._prev.stamp_ns), T_dr[:3, :3],
                                                  cov_dr[:3, :3])
                        if step is not None:
                            T_gnss, cov_gnss = step
            self._buffer.discard_before(t1_imu)
        else:
            flags.imu_timeout = True  # timed out waiting, or IMU absent
        cov_imu = np.full((6, 6), np.nan)
        if fused is None:
            flags.vision_only = True
            T_rel, cov_rel, T_imu = T_vis, cov_vis, np.full((4, 4), np.nan)
            if flags.initialising:  # the gyro's rotation, the pose net's translation (camera + IMU)
                T_rel, cov_rel = T_init, cov_init
            if flags.initialising and cfg.use_gnss:
                scaled = self._gnss_scaled_vision(self._prev.stamp_ns, frame.stamp_ns, T_init, cov_init)
                if scaled is not None:  # the published motion: the pose net's direction, the GNSS distance
                    T_vio, cov_vio = T_init, cov_init
                    T_rel, cov_rel = scaled
                    flags.gnss_aided = True
            if self._state is not None and not flags.initialising:
                self._state = fs.carry_without_imu(self._state, T_vis, dt_s, self._p0)
                self._vio_state = self._state if cfg.baselines else None
                self._dr_state = None  # the IMU-only chain is broken
                self._gnss_dr = None
            elif not flags.initialising:
                self._align.clear()  # the alignment needs consecutive IMU-covered pairs
            gain, nis = float("nan"), float("nan")
        else:
            T_rel, cov_rel, T_imu = fused.T_ck_ck1, fused.cov_ck_ck1, fused.T_ck_ck1_prior
            cov_imu = fused.cov_ck_ck1_prior
            self._state = fused.next_state
            gain, nis = fused.gain_norm, fused.nis
            flags.gated = not fused.accepted
            if not (np.isfinite(T_rel).all() and np.isfinite(cov_rel).all()):
                flags.vision_only, T_rel, cov_rel, gain, nis = True, T_vis, cov_vis, float("nan"), float("nan")
                self._state = None  # re-initialised on the next fused pair
                self._vio_state = None
                flags.reset, flags.reset_reason = True, "filter diverged (non-finite state); restarted"
                with self._stats_lock:
                    self._stats.resets += 1
                    self._stats.last_reset_reason = flags.reset_reason
        if fused is None or self._state is None:  # no fused motion (or it diverged): nothing to consider
            yaw_sens = None
        constrained = yaw_sens is not None
        yaw_std = self._yaw_std() if constrained else 0.0
        cov_rel = self._yaw_considered(cov_rel, yaw_sens)
        T_b, cov_b = relative_to_body(T_rel, cov_rel, self._T_c_base)
        T_ob, cov_ob = self._odom.step(T_b, cov_b)
        # A correlated (scale-like) translation error does not average over frames: the published
        # position covariance adds s^2 p p^T (p: the position since the odometry's origin) on top of the
        # chained per-frame covariance, so it grows with the distance like the drift does.
        s_odom = cfg.gnss_odom_scale_std if flags.gnss_aided else cfg.odom_scale_std
        if s_odom > 0:
            p_o = T_ob[:3, 3]
            cov_ob = cov_ob.copy()
            cov_ob[3:, 3:] += (s_odom * s_odom) * np.outer(p_o, p_o)
        if yaw_std > 0:
            # The trajectory's direction of travel, uncertain by the yaw's 1-sigma, drifts the position across the
            # track in proportion to the distance. Here all of it: the relative motions follow the constraint's
            # yaw only in part (above), but on slipping drives the cross-track drift is as large as the whole
            # yaw's (the tracks' own direction error, the heading) and the partial sensitivity accumulated made
            # the position over-confident across the track (docs/RESULTS.md, twenty-sixth session).
            q = np.array([-T_ob[1, 3], T_ob[0, 3], 0.0])  # z x p
            cov_ob = cov_ob.copy()
            cov_ob[3:, 3:] += (yaw_std * yaw_std) * np.outer(q, q)
        twist, cov_twist = twist_from_relative(T_b, cov_b, dt_s)
        return EstimatorResult(
            stamp_ns=frame.stamp_ns, depth=np.empty((0, 0), np.float32), K=frame.K,
            T_ck_ck1=T_rel, cov_ck_ck1=cov_rel, T_odom_base=T_ob, cov_pose=cov_ob, twist=twist,
            cov_twist=cov_twist, flags=flags, gain_norm=gain, nis=nis, T_ck_ck1_vision=T_vis,
            cov_ck_ck1_vision=cov_vis, T_ck_ck1_imu=T_imu, cov_ck_ck1_imu=cov_imu, T_ck_ck1_dead_reckoning=T_dr,
            cov_ck_ck1_dead_reckoning=cov_dr, T_ck_ck1_vio=T_vio, cov_ck_ck1_vio=cov_vio, T_ck_ck1_gnss=T_gnss,
            cov_ck_ck1_gnss=cov_gnss, gnss_speed_nis=gnss_nis, dt_s=dt_s,
        )

    def _aiding(self, t0_cam_ns: int, t1_cam_ns: int) -> fs.Aiding | None:
        """The GNSS-aided filter's velocity measurements for the interval (camera clock stamps): the
        speed of the newest GNSS epoch inside it (at its own time), and the optional no-side-slip term."""
        cfg = self.config
        aid = self._vehicle_aiding() or fs.Aiding()
        # [t0, t1]: an epoch at the frame time itself that arrived after that frame was processed
        # still updates the next interval (at its start)
        samples = self._gnss.in_interval(t0_cam_ns - 1, t1_cam_ns)
        if samples:
            speed, var = speed_and_variance(samples[-1], cfg.gnss_var_floor)
            if speed >= cfg.gnss_min_speed_m_s:
                gate = cfg.gnss_gate if self._gnss_gated_run < _GNSS_REACQUIRE else None
                aid.speed, aid.speed_var, aid.speed_gate = speed, var, gate
                aid.speed_t_ns = samples[-1].stamp_ns + cfg.time_offset_ns
                if cfg.gnss_vertical:
                    up_var = samples[-1].var[2]
                    aid.vertical_speed = float(samples[-1].v_enu[2])
                    aid.vertical_var = float(up_var) if np.isfinite(up_var) and up_var > cfg.gnss_var_floor \
                        else cfg.gnss_var_floor
        if cfg.gnss_nonholonomic_vertical_std is not None and aid.R_base_b is not None:
            aid.nonholonomic_vertical_var = cfg.gnss_nonholonomic_vertical_std**2
        return aid if aid.speed is not None or aid.R_base_b is not None else None

    def _vehicle_aiding(self) -> fs.Aiding | None:
        """The wheeled vehicle's no-side-slip term (``nonholonomic_std``), or None: the camera + IMU filter's
        whole aiding (it needs no GNSS), and the start of the GNSS-aided filter's (:meth:`_aiding`)."""
        cfg = self.config
        if cfg.nonholonomic_std is None:
            return None
        R = self._R_base_b if self.mount_yaw is None else self.mount_yaw.travel_rotation() @ self._R_base_b
        vertical = None if cfg.nonholonomic_vertical_std is None else cfg.nonholonomic_vertical_std**2
        return fs.Aiding(R_base_b=R, nonholonomic_var=cfg.nonholonomic_std**2, nonholonomic_vertical_var=vertical)

    def _yaw_std(self) -> float:
        """The constraint's yaw 1-sigma the covariances consider: the learned estimate's
        (``nonholonomic_yaw_estimate``), else ``nonholonomic_yaw_std``."""
        return self.config.nonholonomic_yaw_std if self.mount_yaw is None else self.mount_yaw.std

    def _learn_mount_yaw(self, T_vis: np.ndarray, cov_vis: np.ndarray, T_fused: np.ndarray, dt_s: float) -> None:
        """One interval into ``mount_yaw``: the tracks' translation (only the tracks' direction is geometric)
        with the filter's rotation (the gyro's), as base_link's motion; its sideways variance from the tracks'
        translation block alone."""
        assert self.mount_yaw is not None
        self.mount_yaw.predict(dt_s)
        if not self._translation_from_tracks:
            return
        T = np.array(T_vis, dtype=np.float64, copy=True)
        T[:3, :3] = T_fused[:3, :3]
        cov = np.zeros((6, 6))
        cov[3:, 3:] = cov_vis[3:, 3:]
        T_b, cov_b = relative_to_body(T, cov, self._T_c_base)
        turn = float(np.arctan2(T_b[1, 0], T_b[0, 0]))
        self.mount_yaw.measure(T_b[:3, 3], cov_b[3:, 3:], turn, dt_s)

    def _yaw_sensitivity(self, key: str, state_in: fs.CarriedState, step: fs.FusedStep, window: Any, t0_imu: int,
                         t1_imu: int, phi: np.ndarray, trans: np.ndarray, R_meas: np.ndarray, noise: Any,
                         aid: fs.Aiding | None) -> np.ndarray | None:
        """d t / d psi (3,), camera axes: how this interval's fused translation depends on the no-side-slip
        constraint's yaw psi (``nonholonomic_yaw_std`` / the learned one), a consider parameter of the filter.

        A Schmidt consider term by perturbation: a shadow of the filter (``key``: ``main`` or ``vio``) runs every
        interval the same step with the constraint turned by ``_YAW_SHADOW_RAD`` more and the main step's gate
        decisions, and carries its own state, so the difference holds both this interval's constraint and the
        velocity it carried in. Where the tracks see the direction of travel in every frame, the fused motion
        follows the constraint's yaw only in part; the consider term used to assume all of it (``(sigma |t|)^2``
        sideways). A shadow whose main state was replaced (start, reset, a frame without IMU) starts again from
        it. None where the step has no constraint or the yaw is not considered (one ``fuse_step`` saved)."""
        if aid is None or aid.R_base_b is None or not self._yaw_std() > 0:
            self._shadows.pop(key, None)
            return None
        prev = self._shadows.get(key)
        start = prev[0] if prev is not None and prev[1] is state_in else state_in
        c, s = math.cos(_YAW_SHADOW_RAD), math.sin(_YAW_SHADOW_RAD)
        shadow_aid = dataclasses.replace(aid, R_base_b=np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
                                         @ aid.R_base_b)
        if aid.speed is not None:  # the main step's gate decision on the speed, not the shadow's own
            shadow_aid = dataclasses.replace(shadow_aid, speed_gate=None) if step.speed_accepted else \
                dataclasses.replace(shadow_aid, speed=None, vertical_speed=None)
        taken = step.accepted  # the main step's visual update: taken (ungated here) or not at all
        shadow = fs.fuse_step(start, window.stamps_ns, window.gyro, window.accel, t0_imu, t1_imu, self._T_cb_np,
                              phi if taken else None, trans if taken else None, R_meas if taken else None,
                              noise, self._ekf_config, self.config.ekf_backend, None, shadow_aid)
        sens = (shadow.T_ck_ck1[:3, 3] - step.T_ck_ck1[:3, 3]) / _YAW_SHADOW_RAD
        if not (np.isfinite(sens).all() and np.isfinite(shadow.next_state.P0).all()):
            self._shadows.pop(key, None)
            return None
        self._shadows[key] = (shadow.next_state, step.next_state)
        return sens

    def _yaw_considered(self, cov: np.ndarray, sens: np.ndarray | None) -> np.ndarray:
        """The constraint's yaw as a consider parameter on a relative-motion covariance: ``+ sigma^2 s s^T`` on
        the translation, s = :meth:`_yaw_sensitivity`'s, sigma its 1-sigma (:meth:`_yaw_std`)."""
        yaw_std = self._yaw_std()
        if sens is None or yaw_std <= 0 or not np.isfinite(cov).all():
            return cov
        out = cov.copy()
        out[3:, 3:] += (yaw_std * yaw_std) * np.outer(sens, sens)
        return out

    def _gyro_rotation(self, T_vis: np.ndarray, cov_vis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """While the filter initialises: the pose net's motion with the gyro's rotation of the same interval
        (``R_cb dR R_bc``, right perturbation ``R_cb dphi``; the gyro is far better than the pose net)."""
        last = self._align.last_rotation
        if last is None:
            return T_vis, cov_vis
        R_cb = self._T_cb_np[:3, :3]
        T = T_vis.copy()
        T[:3, :3] = R_cb @ last[0] @ R_cb.T
        cov = cov_vis.copy()
        cov[:3, :3] = R_cb @ last[1] @ R_cb.T
        cov[:3, 3:] = 0.0
        cov[3:, :3] = 0.0
        return T, cov

    def _gnss_scaled_vision(
        self, t0_ns: int, t1_ns: int, T_vis: np.ndarray, cov_vis: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """While the filter initialises: the pose net's motion with its translation scaled to the distance
        the GNSS speed integrates to over [t0, t1] (camera clock), the along-track variance then the
        GNSS's. None without GNSS epochs or below ``gnss_min_speed_m_s``.

        With the wheeled-vehicle constraint on (``nonholonomic_std``) the direction is the vehicle's
        instead of the pose net's: base_link moves along its forward axis turned by half the
        interval's (gyro) rotation, the chord of a constant-curvature arc, carried to the camera
        through ``T_c_base``; the cross-track variance is the constraint's (``nonholonomic_std`` dt)^2.
        A pose net that fails (degraded images) then does not steer the start-up frames."""
        cfg = self.config
        dist = gnss_distance(self._gnss.in_interval(t0_ns, t1_ns), self._gnss.at_or_before(t0_ns), t0_ns, t1_ns,
                             cfg.gnss_var_floor)
        p = T_vis[:3, 3]
        norm = float(np.linalg.norm(p))
        dt = (t1_ns - t0_ns) * 1e-9
        if dist is None or norm < 1e-6 or dist[0] < cfg.gnss_min_speed_m_s * dt:
            return None
        T = T_vis.copy()
        cov = cov_vis.copy()
        if cfg.nonholonomic_std:
            R_b = self._T_base_c[:3, :3] @ T_vis[:3, :3] @ self._T_c_base[:3, :3]  # the base's rotation over [t0, t1]
            T_b = np.eye(4)
            T_b[:3, :3] = R_b
            T_b[:3, 3] = dist[0] * (so3_exp_np(0.5 * so3_log_np(R_b)) @ np.array([1.0, 0.0, 0.0]))
            T = self._T_c_base @ T_b @ self._T_base_c
            u = T[:3, 3] / max(float(np.linalg.norm(T[:3, 3])), 1e-9)
            perp = np.eye(3) - np.outer(u, u)
            cov[3:, 3:] = (cfg.nonholonomic_std * dt) ** 2 * perp + dist[1] * np.outer(u, u)
            cov[:3, 3:] = 0.0
            cov[3:, :3] = 0.0
            return T, cov
        T[:3, 3] = p * (dist[0] / norm)
        u = p / norm
        perp = np.eye(3) - np.outer(u, u)
        cov[3:, 3:] = perp @ cov_vis[3:, 3:] @ perp + dist[1] * np.outer(u, u)
        cov[:3, 3:] = cov_vis[:3, 3:] @ perp
        cov[3:, :3] = cov[:3, 3:].T
        return T, cov

    def _refine_start_with_gnss(self, outcome: InitOutcome) -> fs.CarriedState | None:
        """The alignment's start re-solved with the GNSS speeds of its window (``vi_init.refine_with_speeds``:
        fixes the gravity pitch a forward acceleration hides), or None without GNSS covering the window."""
        cfg = self.config
        if not cfg.use_gnss or not cfg.gnss_refine_alignment:
            return None
        speeds = speeds_at(self._gnss.snapshot(), outcome.frame_stamps_ns - cfg.time_offset_ns, cfg.gnss_var_floor)
        if speeds is None or float(np.min(speeds[0])) < cfg.gnss_min_speed_m_s:
            return None
        try:
            state = refine_with_speeds(outcome, self._T_cb_np, speeds[0], speeds[1])
        except np.linalg.LinAlgError:
            return None
        if not (np.isfinite(state.v_ck).all() and np.isfinite(state.g_ck).all() and np.isfinite(state.P0).all()):
            return None
        outcome.speed_refined = True
        return state

    def _gnss_baseline_from_window(self, outcome: InitOutcome, state: fs.CarriedState) -> GnssDeadReckoning | None:
        """The GNSS baseline's start at the window's last frame (``GnssDeadReckoning.start_from_window``)."""
        R_cb = self._T_cb_np[:3, :3]
        R_c0_ck, disp = np.eye(3), np.zeros(3)
        for k in range(outcome.trans.shape[0]):
            disp = disp + R_c0_ck @ outcome.trans[k]
            R_c0_ck = R_c0_ck @ (R_cb @ outcome.delta_R[k] @ R_cb.T)
        off = self.config.time_offset_ns
        disp_enu = gnss_displacement(self._gnss.snapshot(), int(outcome.frame_stamps_ns[0]) - off,
                                     int(outcome.frame_stamps_ns[-1]) - off)
        if disp_enu is None:
            return None
        return GnssDeadReckoning.start_from_window(state.g_ck, R_c0_ck, disp, disp_enu, self._T_cb_np[:3, 3])

    def _start_gnss_dead_reckoning(self, t_cam_ns: int) -> None:
        """Start the GNSS baseline at frame t from the filter's state there and the GNSS epoch at/before it."""
        sample = self._gnss.at_or_before(t_cam_ns)
        if self._state is None or sample is None or (t_cam_ns - sample.stamp_ns) * 1e-9 > 0.2:
            return
        self._gnss_dr = GnssDeadReckoning.start(self._state.g_ck, self._state.v_ck, sample.v_enu, self._T_cb_np[:3, 3])

    def _measurement_cov(self, cov_vis: np.ndarray, trans: np.ndarray, scale_std: float | None = None,
                         adapt: bool = True) -> np.ndarray:
        """The pose net's covariance as the filter uses it: scaled per axis (``pose_var_scale``), plus
        ``pose_scale_std^2 p p^T`` on the translation, a consider term for its slowly varying scale
        error (docs/EKF.md), then matched to the innovations (``pose_noise``) unless ``adapt=False``.
        A translation from tracks keeps its own covariance (its depth-scale term replaces the net's
        scale term; ``pose_var_scale`` is the net's): only its rotation block is scaled."""
        s = self.config.pose_scale_std if scale_std is None else scale_std
        d = self._pose_std_scale
        if self._translation_from_tracks:
            s, d = 0.0, np.r_[d[:3], np.ones(3)]
        out = np.array(cov_vis, dtype=np.float64, copy=True) * np.outer(d, d)  # per-axis calibration
        if s > 0:
            out[3:, 3:] += (s * s) * np.outer(trans, trans)
        return self._adapted(out) if adapt else out

    def _filter_started(self) -> None:
        """A new filter state: its first innovations describe the start, not the pose net."""
        if self.pose_noise is not None:
            self.pose_noise.restart()

    def _adapted(self, cov: np.ndarray) -> np.ndarray:
        return self.pose_noise.apply(cov) if self.pose_noise is not None else cov

    def _init_state(self, vg: tuple[np.ndarray, np.ndarray] | None, accel: np.ndarray) -> fs.CarriedState:
        """v, g at the first fused pair for ``vg_init='nets'`` (the velocity/gravity nets) or a static start."""
        cfg = self.config
        if cfg.vg_init == "nets" and vg is not None:
            v_ck, g_ck = vg
        else:
            v_ck, g_ck = np.zeros(3), fs.static_gravity_c(accel.mean(axis=0), self._T_cb_np)
        return fs.initial_state(v_ck, g_ck, cfg.p0_vel_var, cfg.p0_grav_var, cfg.p0_bias_gyro_var,
                                cfg.p0_bias_accel_var)

    def _account(self, result: EstimatorResult) -> None:
        with self._stats_lock:
            s = self._stats
            s.frames_processed += 1
            if result.flags.vision_only and not result.flags.first_frame:
                s.frames_vision_only += 1
            if result.flags.imu_timeout:
                s.frames_imu_timeout += 1
            n = s.frames_processed
            s.latency_last_s = result.latency_s
            s.latency_mean_s += (result.latency_s - s.latency_mean_s) / n
            s.latency_max_s = max(s.latency_max_s, result.latency_s)
            s.nets_mean_s += (result.timing_s.get("nets", 0.0) - s.nets_mean_s) / n
            s.imu_ekf_mean_s += (result.timing_s.get("imu_ekf", 0.0) - s.imu_ekf_mean_s) / n
            if np.isfinite(result.gain_norm):
                s.last_gain_norm, s.last_nis = result.gain_norm, result.nis
