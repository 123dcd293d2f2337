"""Bookkeeping of ``depth_node``: rates, latencies, bad-input counters and the /diagnostics message.

Kept apart from the node so the node file only declares, converts, delegates and publishes.
Clocks: rates and processing times use the wall clock (``time.monotonic``); the stamp-to-publish
latency uses the node clock (``/clock`` under ``use_sim_time``), as a user measuring it would.
"""

from __future__ import annotations

import functools
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

from dynadepth_core.estimator.types import EstimatorStats

# chi^2 with 6 degrees of freedom at 99.9 %: a pose-net innovation beyond it is suspicious.
NIS_CHI2_6DOF_999 = 22.46


class RateMeter:
    """Events per second over a sliding wall-clock window."""

    def __init__(self, window_s: float = 5.0) -> None:
        self.window_s = window_s
        self._times: deque[float] = deque()
        self.total = 0

    def tick(self, now: float | None = None) -> None:
        """Count one event."""
        now = time.monotonic() if now is None else now
        self._times.append(now)
        self.total += 1
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()

    def rate(self, now: float | None = None) -> float:
        """Events per second in the window (0 with fewer than two events)."""
        now = time.monotonic() if now is None else now
        while self._times and now - self._times[0] > self.window_s:
            self._times.popleft()
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0


class BadInput:
    """Counts bad messages per kind and logs one warning per kind at most every ``period_s``."""

    def __init__(self, warn: Callable[[str], object], period_s: float = 10.0) -> None:
        self._warn = warn
        self.period_s = period_s
        self.counts: dict[str, int] = {}
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def report(self, kind: str, text: str) -> None:
        """Count a bad message of ``kind``; warn unless this kind warned within ``period_s``."""
        now = time.monotonic()
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
            last = self._last.get(kind)
            if last is not None and now - last < self.period_s:
                return
            self._last[kind] = now
            count = self.counts[kind]
        suffix = f" ({count} so far; next warning of this kind in >= {self.period_s:.0f} s)" if count > 1 else ""
        self._warn(f"[{kind}] {text}{suffix}")


class NodeStats:
    """Everything /diagnostics reports (thread-safe enough: counters only grow, deques are bounded)."""

    def __init__(self) -> None:
        self.images = RateMeter()
        self.imu = RateMeter()
        self.depth = RateMeter()
        self.latency_s: deque[float] = deque(maxlen=200)
        self.processing_s: deque[float] = deque(maxlen=200)
        self.frames_dropped_stale = 0
        self.imu_gaps_seen = 0
        self.resets = 0
        self.last_reset_reason = ""
        self.vision_only = False
        self.frames_vision_only = 0
        self.no_camera_info = 0
        self.last_imu_ns: int | None = None

    def count_imu(self, stamp_ns: int, max_gap_ns: int) -> None:
        """One IMU sample arrived: rate, and a gap longer than ``max_gap_ns`` since the previous one."""
        self.imu.tick()
        if self.last_imu_ns is not None and stamp_ns - self.last_imu_ns > max_gap_ns:
            self.imu_gaps_seen += 1
        self.last_imu_ns = stamp_ns

    def count_result(self, flags: Any, processing_s: float, latency_s: float) -> str | None:
        """One published result (``EstimatorFlags``); returns the reason of a filter reset worth a warning."""
        news = None
        if flags.reset and self.depth.total > 0:  # the node's very first frame is no news
            self.resets += 1
            self.last_reset_reason = flags.reset_reason
            news = flags.reset_reason or "reset"
        self.vision_only = bool(flags.vision_only)
        self.frames_vision_only += int(flags.vision_only)
        self.depth.tick()
        self.processing_s.append(processing_s)
        self.latency_s.append(max(latency_s, 0.0))
        return news

    def latency_percentiles(self) -> tuple[float, float]:
        """(p50, p95) stamp-to-publish latency in ms (NaN before the first frame)."""
        if not self.latency_s:
            return float("nan"), float("nan")
        arr = np.asarray(self.latency_s) * 1e3
        return float(np.percentile(arr, 50)), float(np.percentile(arr, 95))

    def diagnostics(
        self, header: Header, name: str, est: EstimatorStats | None, bad: dict[str, int]
    ) -> DiagnosticArray:
        """One DiagnosticArray with the node's status and its key values."""
        now = time.monotonic()
        p50, p95 = self.latency_percentiles()
        proc = float(np.mean(self.processing_s)) * 1e3 if self.processing_s else float("nan")
        values: dict[str, str] = {
            "image_rate_hz": f"{self.images.rate(now):.2f}",
            "imu_rate_hz": f"{self.imu.rate(now):.1f}",
            "depth_rate_hz": f"{self.depth.rate(now):.2f}",
            "frames_received": str(self.images.total),
            "frames_published": str(self.depth.total),
            "frames_dropped_stale": str(self.frames_dropped_stale),
            "latency_p50_ms": f"{p50:.1f}",
            "latency_p95_ms": f"{p95:.1f}",
            "processing_mean_ms": f"{proc:.1f}",
            "imu_received": str(self.imu.total),
            "imu_gaps": str(self.imu_gaps_seen),
            "vision_only": str(self.vision_only).lower(),
            "frames_vision_only": str(self.frames_vision_only),
            "filter_resets": str(self.resets),
            "last_reset_reason": self.last_reset_reason,
            "frames_without_camera_info": str(self.no_camera_info),
        }
        health = "ok"
        if est is not None:
            values.update({
                "estimator_frames_in": str(est.frames_in),
                "estimator_frames_processed": str(est.frames_processed),
                "estimator_frames_dropped": str(est.frames_dropped),
                "estimator_frames_nets_ahead": str(est.frames_nets_ahead),
                "estimator_imu_rejected": str(est.imu_rejected),
                "estimator_imu_overflow": str(est.imu_overflow),
                "estimator_imu_gaps": str(est.imu_gaps),
                "estimator_gnss_in": str(est.gnss_in),
                "estimator_gnss_rejected": str(est.gnss_rejected),
                "estimator_gnss_updates": str(est.gnss_updates),
                "estimator_gnss_gated": str(est.gnss_gated),
                "nets_mean_ms": f"{est.nets_mean_s * 1e3:.1f}",
                "imu_ekf_mean_ms": f"{est.imu_ekf_mean_s * 1e3:.2f}",
                "ekf_gain_norm": f"{est.last_gain_norm:.4g}",
                "ekf_nis": f"{est.last_nis:.3g}",
                "pose_noise_std_scale": " ".join(f"{x:.3g}" for x in est.pose_noise_std_scale),
                # online_scale: the factor on the published depth, measured from the IMU (1 = the net's)
                "depth_scale": f"{est.depth_scale:.4g}",
                "depth_scale_estimate": f"{est.depth_scale_estimate:.4g}",
                "depth_scale_rel_std": f"{est.depth_scale_rel_std:.3g}",
                "depth_scale_windows": f"{est.depth_scale_windows} used, {est.depth_scale_windows_rejected} rejected",
            })
            if np.isfinite(est.mount_yaw_deg):  # nonholonomic_yaw_estimate: the learned direction of travel
                values["mount_yaw_deg"] = f"{est.mount_yaw_deg:.3f} +- {est.mount_yaw_std_deg:.3f}"
                values["mount_yaw_intervals"] = f"{est.mount_yaw_updates} used, {est.mount_yaw_rejected} gated"
            if np.isfinite(est.last_nis) and est.last_nis > NIS_CHI2_6DOF_999:
                health = "innovation above the chi2(6) 99.9 % bound"
        values["filter_health"] = health
        for kind, count in sorted(bad.items()):
            values[f"bad_{kind}"] = str(count)
        status = DiagnosticStatus(name=name, hardware_id="dynadepth", level=DiagnosticStatus.WARN)
        if self.depth.total == 0:
            status.message = "no depth published yet"
        elif self.vision_only:
            status.message = "vision-only: no usable IMU, odometry from the pose net"
        elif health != "ok" or bad:
            status.message = "running; " + (health if health != "ok" else "bad input seen")
        else:
            status.level, status.message = DiagnosticStatus.OK, "running, camera-IMU fusion"
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return DiagnosticArray(header=header, status=[status])


_Callback = TypeVar("_Callback", bound=Callable[..., None])


def guarded(kind: str) -> Callable[[_Callback], _Callback]:
    """Wrap a node callback so no exception escapes into the executor (which would stop the node):
    it is reported to the node's ``bad`` (:class:`BadInput`) under ``kind``."""

    def wrap(fn: _Callback) -> _Callback:
        @functools.wraps(fn)
        def inner(self: Any, *args: Any) -> None:
            try:
                fn(self, *args)
            except Exception as err:  # a bug or a library failure must not kill the node
                self.bad.report(kind, f"{type(err).__name__}: {err}")

        return inner  # type: ignore[return-value]

    return wrap


def take_queued(sub: Any) -> tuple[Any, bool]:
    """The next queued message of an rclpy subscription (rclpy's own take call, no executor round):
    ``(message or None, supported)``; ``supported`` is False on an rclpy without that call."""
    try:
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
    except AttributeError:
        return None, False
    return (None if taken is None else taken[0]), True

