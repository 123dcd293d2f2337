"""The depth net's scale on this drive, measured at run time (``online_scale``, docs/ESTIMATOR.md).

A model learned its metric scale from the sensors of its training drives (``velocity_source``: the IMU
alone, or GNSS speed); on a drive it has not seen, its depth can be off by a factor that depends on the
scene (drone and handheld test drives, fifteenth session: 0.71-1.08 over 15 s, and wandering within a
drive). The sensor it learned from measures that factor here too. The visual translation from tracks
lifted with the predicted depth (``visual_translation: tracks``) scales exactly with the depth (a depth
``a d`` fits the translation ``a t`` with the same reprojections), so

* ``imu``: the free-scale visual-inertial alignment (:func:`dynadepth_core.imu.alignment.
  align_visual_inertial`, VINS-Mono's linear alignment refined on the gravity sphere) of a window of
  such translations against the IMU preintegration of the same intervals (with the filter's current
  bias estimates) measures ``s = metric / predicted``; the filter's own start-up window is the first.
  Windows with too little excitation (the solve's ``condition`` below ``min_condition``: a car's
  gentle speed changes are confounded with a gravity tilt, and its windows give confidently wrong
  scales) are skipped and counted;
* ``gnss``: the distance the GNSS speed integrates to over a window, over the length of the window's
  translations, measures the same ``s`` (:meth:`OnlineScale.add_distance`).

A window spans the newest ``window_s`` of consecutive intervals and is solved every ``solve_every``
intervals (windows overlap). Windows whose relative 1-sigma exceeds ``max_window_std`` are not used and
are counted. The used ones are combined by a scalar Kalman filter on ``x = log s`` with a random walk of
``walk_per_sqrt_s`` per square-root second (the scale wanders as the scene changes) and a floor
``min_window_std`` on each window's relative 1-sigma (its errors are correlated from frame to frame,
which the window's covariance does not know). The estimate is *applied* - the published depth
multiplied by ``s``, the filter's visual translation and its covariance scaled with it - once its
relative 1-sigma is at most ``apply_std``, and stays applied; until then ``s`` is 1 and the depth is the
net's.

Nothing here reads ground truth; the windows always see the net's own (unscaled) translations, so the
estimate is of the net, not of its residual after correction.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch

from dynadepth_core.estimator.vi_init import InitOutcome
from dynadepth_core.imu import preintegrate
from dynadepth_core.imu.alignment import AlignmentResult, align_visual_inertial
from dynadepth_core.imu.errors import ImuError
from dynadepth_core.imu.types import ImuNoise

__all__ = ["OnlineScale", "ScaleEstimate"]


@dataclass
class ScaleEstimate:
    """A snapshot: ``scale`` (applied, 1.0 while not applied), ``estimate`` / ``rel_std`` (the running
    estimate and its relative 1-sigma, NaN before the first window), ``applied``, window counts (used; solved
    but too uncertain; not solvable: ill-conditioned), the newest window's scale and relative 1-sigma."""

    scale: float = 1.0
    estimate: float = float("nan")
    rel_std: float = float("nan")
    applied: bool = False
    windows_used: int = 0
    windows_rejected: int = 0
    windows_ill_conditioned: int = 0
    last_window_scale: float = float("nan")
    last_window_rel_std: float = float("nan")


@dataclass
class OnlineScale:
    """Running estimate of the depth net's scale from free-scale alignment windows (module docstring).

    T_cb (4, 4): camera-from-IMU extrinsics; noise: IMU noise densities (preintegration covariance);
    window_s [s]: a window's span (the newest consecutive intervals); solve_every: intervals between
    two solves (windows overlap when it is shorter than the window); min_condition: the solve's
    excitation threshold; max_window_std: largest relative 1-sigma of a used window; min_window_std:
    floor on a window's relative 1-sigma; walk_per_sqrt_s: random walk of log-scale [1/sqrt(s)];
    apply_std: relative 1-sigma at which the estimate is applied.
    """

    T_cb: np.ndarray
    noise: ImuNoise
    window_s: float = 2.0
    solve_every: int = 10
    min_condition: float = 20.0
    max_window_std: float = 0.08
    min_window_std: float = 0.02
    walk_per_sqrt_s: float = 0.05
    apply_std: float = 0.05
    _x: float = float("nan")  # log scale
    _P: float = float("inf")  # its variance
    _t_ns: int | None = None  # stamp of the estimate (end of its last window; the clock the windows are fed in)
    _used: int = 0
    _rejected: int = 0
    _ill: int = 0
    _since_solve: int = 0  # intervals since the last solve (an instance is fed one kind: add or add_distance)
    _last: tuple[float, float] = (float("nan"), float("nan"))
    _applied: bool = False
    _intervals: deque[_Interval] = field(default_factory=deque)  # preintegrated, oldest first
    _pending: deque[_Pending] = field(default_factory=deque)  # newer ones, not yet preintegrated
    _bias: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
    _distances: deque[tuple[float, float, float, float]] = field(default_factory=deque)  # dt, gnss, var, visual

    def __post_init__(self) -> None:
        for name in ("window_s", "max_window_std", "min_window_std", "apply_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"online scale: {name} must be a positive number, got {value}")
        if int(self.solve_every) < 1:
            raise ValueError(f"online scale: solve_every must be >= 1 interval, got {self.solve_every}")
        if not (math.isfinite(self.walk_per_sqrt_s) and self.walk_per_sqrt_s >= 0):
            raise ValueError(f"online scale: walk_per_sqrt_s must be >= 0, got {self.walk_per_sqrt_s}")

    # ------------------------------------------------------------------------------------ input
    def seed(self, outcome: InitOutcome, applied: float = 1.0) -> bool:
        """The filter's start-up window: its free-scale solve is a window like the others (if usable).
        ``applied``: the scale its translations already carried (after a reset; 1.0 the first time).
        Returns True when it was used."""
        if outcome.free is None or not outcome.frame_stamps_ns.size:
            return False
        free = outcome.free
        if applied != 1.0:
            free = dataclasses.replace(free, scale=free.scale * applied, scale_std=free.scale_std * applied)
        return self._take_solve(free, int(outcome.frame_stamps_ns[-1]))

    def add(
        self, stamps_ns: np.ndarray, gyro: np.ndarray, accel: np.ndarray, t0_ns: int, t1_ns: int,
        T_vis: np.ndarray, cov_vis: np.ndarray, bias_gyro: np.ndarray | None = None,
        bias_accel: np.ndarray | None = None,
    ) -> bool:
        """One IMU-covered interval [t0, t1] (IMU clock, int ns; the IMU samples (M,), (M, 3) rad/s, (M, 3)
        m/s^2 bracketing it) with the net's own visual ``T_ck_ck1`` (4, 4) (translation from tracks,
        unscaled) and its covariance (6, 6) ``[rot, trans]``; ``bias_gyro`` / ``bias_accel`` (3,): the
        filter's current bias estimates (zero if None). Returns True when a window was solved and used.

        The preintegration waits for the next solve, which preintegrates all waiting intervals in one
        batched call (one call per interval costs ~10 ms of torch overhead at a 200 Hz IMU)."""
        self._pending.append(_Pending(np.asarray(stamps_ns, np.int64).copy(), np.asarray(gyro, np.float64).copy(),
                                      np.asarray(accel, np.float64).copy(), int(t0_ns), int(t1_ns),
                                      np.asarray(T_vis, np.float64).copy(), np.asarray(cov_vis, np.float64).copy()))
        self._bias = (bias_gyro, bias_accel)
        dts = [i.dt for i in self._intervals] + [(p.t1_ns - p.t0_ns) * 1e-9 for p in self._pending]
        while len(dts) > 2 and sum(dts) - dts[0] >= self.window_s - 1e-6:  # keep the newest window_s
            dts.pop(0)
            (self._intervals if self._intervals else self._pending).popleft()
        self._since_solve += 1
        if sum(dts) < self.window_s - 1e-6 or self._since_solve < self.solve_every:
            return False
        self._since_solve = 0
        self._preintegrate_pending()
        res = self._solve()
        if res is None:
            return False
        return self._take_solve(res, int(t1_ns))

    def add_distance(self, t1_ns: int, dt_s: float, gnss_m: float, gnss_var_m2: float, visual_m: float) -> bool:
        """``online_scale: gnss``: one interval ending at ``t1_ns`` (any clock, int ns) of ``dt_s`` [s]: the
        distance the GNSS speed integrates to [m] with its variance [m^2], and the length of the net's own
        (unscaled) visual translation [m]. Every ``solve_every`` intervals the newest ``window_s`` give
        ``s = sum(gnss) / sum(visual)`` with relative 1-sigma ``sqrt(sum var) / sum(gnss)`` (floored by
        ``min_window_std``: the GNSS error is slow, not white). Returns True when a window was used."""
        self._distances.append((float(dt_s), float(gnss_m), float(gnss_var_m2), float(visual_m)))
        while len(self._distances) > 2 and sum(d[0] for d in self._distances) - self._distances[0][0] \
                >= self.window_s - 1e-6:
            self._distances.popleft()
        self._since_solve += 1
        if sum(d[0] for d in self._distances) < self.window_s - 1e-6 or self._since_solve < self.solve_every:
            return False
        self._since_solve = 0
        gnss, var, visual = (sum(d[i] for d in self._distances) for i in (1, 2, 3))
        if not (gnss > 0 and visual > 0):
            self._ill += 1
            return False
        return self._take(gnss / visual, math.sqrt(max(var, 0.0)) / gnss, int(t1_ns), True)

    def break_chain(self) -> None:
        """The chain of consecutive intervals broke (IMU gap, a pair without tracks, a reset)."""
        self._intervals.clear()
        self._pending.clear()
        self._distances.clear()
        self._since_solve = 0

    # ----------------------------------------------------------------------------------- output
    @property
    def applied(self) -> bool:
        """Once the estimate is good enough it stays applied (no jump back to the net's scale)."""
        return self._applied

    @property
    def scale(self) -> float:
        """The factor to apply to the net's depth and visual translation now (1.0 until applied)."""
        return math.exp(self._x) if self.applied else 1.0

    @property
    def rel_std(self) -> float:
        return math.sqrt(self._P) if math.isfinite(self._x) else float("nan")

    def snapshot(self) -> ScaleEstimate:
        return ScaleEstimate(self.scale, math.exp(self._x) if math.isfinite(self._x) else float("nan"),
                             self.rel_std, self.applied, self._used, self._rejected, self._ill, *self._last)

    # -------------------------------------------------------------------------------- internals
    def _preintegrate_pending(self) -> None:
        if not self._pending:
            return
        pend = list(self._pending)
        self._pending.clear()
        stamps = np.concatenate([p.stamps_ns for p in pend])
        stamps, first = np.unique(stamps, return_index=True)  # neighbouring windows share their bracket samples
        gyro = np.concatenate([p.gyro for p in pend])[first]
        accel = np.concatenate([p.accel for p in pend])[first]
        bg, ba = (None if b is None else torch.as_tensor(np.asarray(b, np.float64)) for b in self._bias)
        try:
            pre = preintegrate(stamps, gyro, accel, np.array([p.t0_ns for p in pend]),
                               np.array([p.t1_ns for p in pend]), bias_gyro=bg, bias_accel=ba, noise=self.noise)
        except ImuError:  # samples that do not cover an interval: the chain restarts (counted)
            self._ill += 1
            self._intervals.clear()
            return
        for k, p in enumerate(pend):
            self._intervals.append(_Interval(
                pre.delta_R[k].numpy().copy(), pre.alpha[k].numpy().copy(), pre.beta[k].numpy().copy(),
                float(pre.dt[k]), pre.cov[k].numpy().copy(), p.T_vis[:3, :3].copy(), p.T_vis[:3, 3].copy(),
                p.cov_vis))

    def _solve(self) -> AlignmentResult | None:
        ivs = list(self._intervals)
        try:
            res = align_visual_inertial(
                R_ck_ck1=np.array([i.R_vis for i in ivs]), p_ck_ck1=np.array([i.p_vis for i in ivs]),
                delta_R=np.array([i.delta_R for i in ivs]), alpha=np.array([i.alpha for i in ivs]),
                beta=np.array([i.beta for i in ivs]), dt=np.array([i.dt for i in ivs]), T_cb=self.T_cb,
                pose_cov=np.array([i.cov_vis for i in ivs]), imu_cov=np.array([i.cov_imu for i in ivs]),
                fix_scale=None, min_condition=self.min_condition)
        except (ImuError, np.linalg.LinAlgError):
            res = None
        if res is None or not res.ok:
            self._ill += 1  # weak excitation (e.g. steady speed) or an inconsistent window: skipped, counted
            return None
        return res

    def _take_solve(self, res: AlignmentResult, t_ns: int) -> bool:
        rel = float(res.scale_std / res.scale) if res.scale > 0 else float("inf")
        # ``ok`` and the excitation (the start-up window's free solve is made without a condition threshold)
        return self._take(float(res.scale), rel, t_ns, res.ok and res.condition >= self.min_condition)

    def _take(self, scale: float, rel: float, t_ns: int, usable: bool) -> bool:
        """One window's scale and relative 1-sigma into the running estimate (if usable and precise)."""
        self._last = (scale, rel)
        if not (usable and scale > 0 and math.isfinite(rel) and rel <= self.max_window_std):
            self._rejected += 1
            return False
        z, r = math.log(scale), max(rel, self.min_window_std) ** 2
        if not math.isfinite(self._x):
            self._x, self._P = z, r
        else:
            dt = max(0.0, (t_ns - (self._t_ns or t_ns)) * 1e-9)
            P = self._P + self.walk_per_sqrt_s ** 2 * dt
            k = P / (P + r)
            self._x, self._P = self._x + k * (z - self._x), (1.0 - k) * P
        self._t_ns = t_ns
        self._used += 1
        self._applied = self._applied or math.sqrt(self._P) <= self.apply_std
        return True


@dataclass
class _Pending:
    """One interval waiting for its preintegration: its IMU samples, bounds and the net's relative pose."""

    stamps_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    t0_ns: int
    t1_ns: int
    T_vis: np.ndarray
    cov_vis: np.ndarray


@dataclass
class _Interval:
    """One interval's preintegration (body frame) and the net's visual relative pose (camera frame)."""

    delta_R: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    dt: float
    cov_imu: np.ndarray
    R_vis: np.ndarray
    p_vis: np.ndarray
    cov_vis: np.ndarray
