"""Run-time filter initialisation from visual-inertial alignment (issue #18 point 4, docs/ESTIMATOR.md).

After a (re)start the estimator has no velocity or gravity. It collects the first frame intervals
that the IMU covers - the pose net's relative pose with its covariance and the IMU preintegration
of the same interval - and, once they span ``align_window_s`` (default 1 s), solves
:func:`dynadepth_core.imu.alignment.align_visual_inertial` over them. The shipped nets are metric,
so the solve fixes the scale to ``align_fix_scale`` (1.0) and estimates per-frame velocities and
gravity on the 9.81 sphere; a free-scale solve of the same window is kept as a diagnostic (how
well the IMU confirms the pose net's scale). The filter starts at the window's last frame with
``v`` and ``g`` re-expressed there and their covariance from the solve. Until then the estimator
publishes the pose net alone (``flags.vision_only``). If the solve is ill-conditioned the window
slides (oldest interval dropped once it exceeds ``align_max_window_s``) and is retried each frame.
Never uses ground truth, never the velocity/gravity heads.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from dynadepth_core.estimator.filter_state import CarriedState, initial_state
from dynadepth_core.imu import preintegrate_interval, slice_interval
from dynadepth_core.imu.alignment import AlignmentResult, align_visual_inertial
from dynadepth_core.imu.types import ImuNoise

__all__ = ["AlignmentWindow", "InitOutcome"]

_MIN_VEL_VAR = 1e-4  # (m/s)^2 floor: the solve's covariance assumes the pose net's stated noise
_MIN_GRAV_VAR = 1e-4  # (m/s^2)^2 floor: the sphere solve has no radial variance, but a tilt error
# of 2 deg moves the re-expressed 3-vector radially by ~|g| dtheta^2 / 2 = 6e-3 m/s^2


@dataclass
class InitOutcome:
    """A successful initialisation: the state at the window's last frame and both solves."""

    state: CarriedState
    fixed: AlignmentResult
    free: AlignmentResult | None
    intervals: int
    window_s: float


@dataclass
class AlignmentWindow:
    """Collects intervals until the alignment can start the filter.

    T_cb (4, 4) extrinsics; noise: IMU densities (for the preintegration covariance);
    window_s / max_window_s [s]; fix_scale (None: free scale); min_condition: see ``align_visual_inertial``.
    """

    T_cb: np.ndarray
    noise: ImuNoise
    window_s: float = 1.0
    max_window_s: float = 3.0
    fix_scale: float | None = 1.0
    min_condition: float = 10.0
    p0_bias_gyro_var: float = 1e-8
    p0_bias_accel_var: float = 1e-2
    _rot: list[np.ndarray] = field(default_factory=list)
    _trans: list[np.ndarray] = field(default_factory=list)
    _cov: list[np.ndarray] = field(default_factory=list)
    _pre: list[tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]] = field(default_factory=list)
    last: AlignmentResult | None = None
    attempts: int = 0

    def clear(self) -> None:
        """Drop everything (reset, IMU gap, vision-only frame: the chain of intervals is broken)."""
        self._rot.clear()
        self._trans.clear()
        self._cov.clear()
        self._pre.clear()

    @property
    def span_s(self) -> float:
        return float(sum(p[3] for p in self._pre))

    def add(
        self, stamps_ns: np.ndarray, gyro: np.ndarray, accel: np.ndarray, t0_ns: int, t1_ns: int,
        T_vis: np.ndarray, cov_vis: np.ndarray,
    ) -> InitOutcome | None:
        """Add one interval (IMU window bracketing [t0, t1], the pose net's ``T_ck_ck1`` and
        covariance [rot, trans]); returns the initialisation once the window aligns, else None."""
        iv = slice_interval(torch.from_numpy(stamps_ns), torch.from_numpy(gyro), torch.from_numpy(accel),
                            int(t0_ns), int(t1_ns))
        pre = preintegrate_interval(iv, noise=self.noise)
        self._pre.append((pre.delta_R[0].numpy().copy(), pre.alpha[0].numpy().copy(), pre.beta[0].numpy().copy(),
                          float(pre.dt[0]), pre.cov[0].numpy().copy()))
        self._rot.append(np.asarray(T_vis[:3, :3], float).copy())
        self._trans.append(np.asarray(T_vis[:3, 3], float).copy())
        self._cov.append(np.asarray(cov_vis, float).copy())
        while len(self._pre) > 2 and self.span_s > self.max_window_s + 1e-9:
            for lst in (self._rot, self._trans, self._cov, self._pre):
                lst.pop(0)
        if self.span_s < self.window_s - 1e-6 or len(self._pre) < 2:
            return None
        return self._solve()

    def _solve(self) -> InitOutcome | None:
        dR, al, be, dt, cov = (np.array([p[i] for p in self._pre]) for i in range(5))
        args: dict[str, Any] = dict(R_ck_ck1=np.array(self._rot), p_ck_ck1=np.array(self._trans), delta_R=dR,
                                    alpha=al, beta=be, dt=dt, T_cb=self.T_cb, pose_cov=np.array(self._cov),
                                    imu_cov=cov)
        self.attempts += 1
        res = align_visual_inertial(**args, fix_scale=self.fix_scale, min_condition=self.min_condition)
        self.last = res
        if not res.ok:
            return None
        free = res if self.fix_scale is None else align_visual_inertial(**args, min_condition=0.0)
        # Re-express g at the last frame: G_N = R_{c_N c_0} from the gyro chain the solve used.
        R_cb = self.T_cb[:3, :3]
        R_c0_cN = np.eye(3)
        for k in range(dR.shape[0]):
            R_c0_cN = R_c0_cN @ (R_cb @ dR[k] @ R_cb.T)
        G_N = R_c0_cN.T
        cov_v = res.cov_v_ck[-1] + _MIN_VEL_VAR * np.eye(3)
        cov_g = G_N @ res.cov_g_c0 @ G_N.T + _MIN_GRAV_VAR * np.eye(3)
        state = initial_state(res.v_ck[-1], G_N @ res.g_c0, 1.0, 1.0, self.p0_bias_gyro_var, self.p0_bias_accel_var,
                              cov_v=cov_v, cov_g=cov_g)
        outcome = InitOutcome(state, res, free, len(self._pre), self.span_s)
        self.clear()
        return outcome
