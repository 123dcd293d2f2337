"""GNSS velocity at run time: the message buffer, the speed measurement, and a GNSS dead-reckoning baseline.

A GNSS receiver reports a velocity vector in a local level frame (``geometry_msgs/
TwistWithCovarianceStamped`` on ``/gnss/velocity``, ENU, covariance in the message). The filter is
camera-centric and has no heading, so the estimator uses the **speed** ``|v|`` (frame-free; the
measurement DynaDepth's L_vg uses in training, paper Sec. 3.3) as an EKF update of the interval the
epoch falls in (:class:`dynadepth_core.ekf.VelocityAiding`), at the epoch's own time: receivers run
on their own clock (the simulated one 37 ms after the camera), so the epoch becomes an interpolated
IMU sample of the interval and the model uses the filter's velocity there (:func:`ekf.update.speed_model`).

:class:`GnssDeadReckoning` is the "GNSS alone" baseline of ``dynadepth eval`` (row ``gnss``): the
GNSS velocity integrated over each frame interval, rotated into the camera with the gyro attitude;
its initial attitude comes from the filter's initialisation (gravity = tilt, velocity direction =
heading against the GNSS course). Never fused.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = [
    "GnssBuffer", "GnssDeadReckoning", "GnssSample", "gnss_displacement", "gnss_distance", "speed_and_variance",
    "speeds_at",
    "triad_rotation",
]

_ATTITUDE_STD_RAD = 0.01  # nominal attitude 1-sigma of the GNSS baseline (tilt/heading from the initialisation)


@dataclass(frozen=True)
class GnssSample:
    """One GNSS velocity epoch: stamp on the camera clock [ns], v (3,) [m/s] ENU, var (3,) [(m/s)^2]."""

    stamp_ns: int
    v_enu: np.ndarray
    var: np.ndarray


def speed_and_variance(sample: GnssSample, var_floor: float) -> tuple[float, float]:
    """``|v|`` and its variance ``u^T diag(var) u`` (u = v/|v|), floored at ``var_floor`` (NaN var -> floor)."""
    speed = float(np.linalg.norm(sample.v_enu))
    u = sample.v_enu / max(speed, 1e-9)
    var = np.where(np.isfinite(sample.var) & (sample.var > 0), sample.var, var_floor)
    return speed, max(float(u * u @ var), var_floor)


def _integrate(t_ns: np.ndarray, y: np.ndarray, t0_ns: int, t1_ns: int) -> np.ndarray:
    """``int_t0^t1 y dt`` [y * s] of samples ``y (N, D)`` at stamps ``t_ns (N,)``: linear between them,
    held constant beyond the outermost, trapezoid rule on the stamps inside [t0, t1]."""
    grid = np.concatenate([[float(t0_ns)], t_ns[(t_ns > t0_ns) & (t_ns < t1_ns)], [float(t1_ns)]])
    yg = np.stack([np.interp(grid, t_ns, y[:, j]) for j in range(y.shape[1])], axis=1)
    return (0.5 * (yg[:-1] + yg[1:]) * (np.diff(grid) * 1e-9)[:, None]).sum(0)


def gnss_distance(
    samples: list[GnssSample], before: GnssSample | None, t0_ns: int, t1_ns: int, var_floor: float
) -> tuple[float, float] | None:
    """Distance [m] the GNSS speed integrates to over [t0, t1] (trapezoid over the epochs inside,
    ``before`` the newest at/before t0; held constant beyond them) and its variance [m^2]
    (the speed variance times dt^2: the error is mostly slow over one interval)."""
    pts = ([before] if before is not None else []) + list(samples)
    if not pts:
        return None
    t = np.array([s.stamp_ns for s in pts], dtype=np.float64)
    sv = np.array([speed_and_variance(s, var_floor) for s in pts])
    dt = float((t1_ns - t0_ns) * 1e-9)
    return float(_integrate(t, sv[:, :1], t0_ns, t1_ns)[0]), float(sv[:, 1].mean()) * dt * dt


def speeds_at(
    samples: list[GnssSample], stamps_ns: np.ndarray, var_floor: float, max_extrapolation_s: float = 0.15
) -> tuple[np.ndarray, np.ndarray] | None:
    """Speeds (K,) [m/s] and variances (K,) at ``stamps_ns`` (K,) (camera clock), linear between epochs
    and extrapolated from the two outermost ones beyond either end (by at most ``max_extrapolation_s``);
    None when the epochs do not cover the stamps so."""
    if len(samples) < 2:
        return None
    t = np.array([s.stamp_ns for s in samples], dtype=np.float64)
    sv = np.array([speed_and_variance(s, var_floor) for s in samples])
    q = np.asarray(stamps_ns, dtype=np.float64)
    reach = max_extrapolation_s * 1e9
    if q.min() < t[0] - reach or q.max() > t[-1] + reach:
        return None
    out = np.interp(q, t, sv[:, 0])
    var = np.interp(q, t, sv[:, 1])
    for side, (i, j) in (("late", (-1, -2)), ("early", (0, 1))):
        mask = q > t[-1] if side == "late" else q < t[0]
        if mask.any():  # linear from the two outermost epochs; extrapolation amplifies the white part
            slope = (sv[i, 0] - sv[j, 0]) / (t[i] - t[j])
            frac = np.abs(q[mask] - t[i]) / abs(t[i] - t[j])
            out[mask] = sv[i, 0] + slope * (q[mask] - t[i])
            var[mask] = sv[i, 1] * ((1 + frac) ** 2 + frac**2)
    return out, var


class GnssBuffer:
    """Thread-safe bounded buffer of GNSS epochs in camera-clock stamps (``push`` from any thread)."""

    def __init__(self, capacity: int = 64) -> None:
        self._items: deque[GnssSample] = deque(maxlen=capacity)
        self._lock = threading.Lock()

    def push(self, stamp_cam_ns: int, v_enu: np.ndarray, var: np.ndarray) -> str | None:
        """Append one epoch; returns None, or why it was rejected (non-finite, wrong shape, out of order)."""
        v = np.asarray(v_enu, dtype=np.float64).reshape(-1)
        c = np.asarray(var, dtype=np.float64).reshape(-1)
        if v.shape != (3,) or c.shape != (3,):
            return f"GNSS velocity needs 3 components and 3 variances, got {v.shape} and {c.shape}"
        if not np.isfinite(v).all():
            return "GNSS velocity holds NaN/inf"
        with self._lock:
            if self._items and stamp_cam_ns <= self._items[-1].stamp_ns:
                return "GNSS stamp not newer than the previous one"
            self._items.append(GnssSample(int(stamp_cam_ns), v, c))
        return None

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def newest_stamp(self) -> int | None:
        """Stamp of the newest epoch (camera clock), or None."""
        with self._lock:
            return self._items[-1].stamp_ns if self._items else None

    def snapshot(self) -> list[GnssSample]:
        """All buffered epochs, oldest first."""
        with self._lock:
            return list(self._items)

    def in_interval(self, t0_ns: int, t1_ns: int) -> list[GnssSample]:
        """Epochs with ``t0 < t <= t1`` (camera clock), oldest first."""
        with self._lock:
            return [s for s in self._items if t0_ns < s.stamp_ns <= t1_ns]

    def at_or_before(self, t_ns: int) -> GnssSample | None:
        """The newest epoch at or before ``t`` (camera clock)."""
        with self._lock:
            for s in reversed(self._items):
                if s.stamp_ns <= t_ns:
                    return s
        return None


def triad_rotation(a1: np.ndarray, a2: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """TRIAD: the rotation ``R_ab`` with ``a1 ~ R_ab b1`` exactly in direction and ``a2 ~ R_ab b2`` as
    well as the first allows (Black 1964). a1, b1 primary (here gravity), a2, b2 secondary (velocity)."""

    def frame(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        e1 = x / np.linalg.norm(x)
        e2 = np.cross(x, y)
        e2 = e2 / np.linalg.norm(e2)
        return np.stack([e1, e2, np.cross(e1, e2)], axis=1)

    return frame(a1, a2) @ frame(b1, b2).T


def gnss_displacement(samples: list[GnssSample], t0_ns: int, t1_ns: int) -> np.ndarray | None:
    """Displacement (3,) [m] ENU over [t0, t1] (camera clock): the GNSS velocity integrated by the
    trapezoid rule over the epochs, linear between them and held beyond the outermost; None without any."""
    if not samples:
        return None
    t = np.array([s.stamp_ns for s in samples], dtype=np.float64)
    return _integrate(t, np.array([s.v_enu for s in samples]), t0_ns, t1_ns)


class GnssDeadReckoning:
    """GNSS velocity integrated with the gyro attitude (a baseline: camera-frame relative motions).

    Started with ``R_ck_enu`` (3, 3) at a frame; each :meth:`step` integrates the GNSS velocity
    (trapezoid over the epochs inside the interval, held constant beyond the newest one) into the
    IMU's displacement in ENU, expresses it in c_k and moves the camera-IMU lever arm with the
    gyro's relative rotation ``R_ck_ck1``.
    """

    def __init__(self, R_ck_enu: np.ndarray, p_cb: np.ndarray) -> None:
        self.R_ck_enu = np.asarray(R_ck_enu, dtype=np.float64).copy()
        self.p_cb = np.asarray(p_cb, dtype=np.float64).copy()

    @staticmethod
    def start_from_window(
        g_cN: np.ndarray, R_c0_cN: np.ndarray, disp_c0: np.ndarray, disp_enu: np.ndarray, p_cb: np.ndarray
    ) -> GnssDeadReckoning | None:
        """At the alignment window's last frame N: tilt from the filter's gravity, heading from the
        direction of the window's displacement (the pose net's, chained with the gyro, ``disp_c0`` in
        c_0 axes; its direction is good to ~0.5 %, its scale is not used) against the GNSS one
        (``disp_enu``). None when the displacement is too short for a heading."""
        if np.linalg.norm(disp_enu[:2]) < 2.0 or np.linalg.norm(disp_c0) < 1.0:
            return None
        g_c0 = R_c0_cN @ g_cN
        R_c0_enu = triad_rotation(g_c0, disp_c0, np.array([0.0, 0.0, 1.0]), disp_enu)
        return GnssDeadReckoning(R_c0_cN.T @ R_c0_enu, p_cb)

    @staticmethod
    def start(g_ck: np.ndarray, v_ck: np.ndarray, v_enu: np.ndarray, p_cb: np.ndarray) -> GnssDeadReckoning | None:
        """From the filter's gravity (up) and velocity in c_k and the GNSS velocity at that frame; None
        when the velocity is too small or parallel to gravity to give a heading."""
        up = np.array([0.0, 0.0, 1.0])
        if np.linalg.norm(np.cross(v_ck, g_ck)) < 0.5 * np.linalg.norm(g_ck) or np.linalg.norm(v_enu[:2]) < 0.5:
            return None
        return GnssDeadReckoning(triad_rotation(g_ck, v_ck, up, v_enu), p_cb)

    def step(
        self, t0_ns: int, t1_ns: int, samples: list[GnssSample], before: GnssSample | None, R_ck_ck1: np.ndarray,
        cov_rot: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Relative camera motion ``T_ck_ck1`` (4, 4) and its nominal covariance (6, 6) [rot, trans]
        over [t0, t1] (camera clock); ``samples`` the epochs inside, ``before`` the newest one at or
        before t0. None without any epoch to integrate."""
        pts = ([before] if before is not None else []) + list(samples)
        dp_enu = gnss_displacement(pts, t0_ns, t1_ns)
        if dp_enu is None:
            return None
        dt = float((t1_ns - t0_ns) * 1e-9)
        var = np.nanmean(np.array([s.var for s in pts]), axis=0)
        var = np.where(np.isfinite(var), var, 0.01)
        T = np.eye(4)
        T[:3, :3] = R_ck_ck1
        T[:3, 3] = self.R_ck_enu @ dp_enu - R_ck_ck1 @ self.p_cb + self.p_cb
        cov = np.zeros((6, 6))
        cov[:3, :3] = cov_rot
        R = self.R_ck_enu
        cov[3:, 3:] = R @ np.diag(var) @ R.T * dt * dt + (_ATTITUDE_STD_RAD**2) * float(dp_enu @ dp_enu) * np.eye(3)
        self.R_ck_enu = R_ck_ck1.T @ self.R_ck_enu
        return T, cov
