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
from dynadepth_core.imu.alignment import AlignmentResult, align_visual_inertial, model_translations
from dynadepth_core.imu.types import ImuNoise

__all__ = ["AlignmentWindow", "InitOutcome", "refine_with_speeds"]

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
    frame_stamps_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (N+1,) IMU clock
    delta_R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))  # (N, 3, 3) R_bk_bk+1
    beta: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) velocity preintegration in b_k
    dt: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,) s
    speed_refined: bool = False
    rot: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))  # (N, 3, 3) pose net R_ck_ck+1
    trans: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) pose net p_ck_ck+1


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
    _t: list[tuple[int, int]] = field(default_factory=list)
    smooth_min_intervals: int = 0
    last: AlignmentResult | None = None
    attempts: int = 0
    last_rotation: tuple[np.ndarray, np.ndarray] | None = None  # the newest interval's gyro R_bk_bk+1, cov (3, 3)
    # the newest interval's translation p_ck_ck+1 (3,) in camera axes from a solve of the window so far
    # (``smooth_min_intervals``), set by each ``add`` (also the one whose solve starts the filter, which then
    # clears the window); None when off, with too few intervals or when the solve failed
    newest_translation: np.ndarray | None = None

    def clear(self) -> None:
        """Drop everything (reset, IMU gap, vision-only frame: the chain of intervals is broken)."""
        self._rot.clear()
        self._trans.clear()
        self._cov.clear()
        self._pre.clear()
        self._t.clear()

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
        self.last_rotation = (self._pre[-1][0], self._pre[-1][4][:3, :3] + self.p0_bias_gyro_var
                              * self._pre[-1][3] ** 2 * np.eye(3))
        self._rot.append(np.asarray(T_vis[:3, :3], float).copy())
        self._trans.append(np.asarray(T_vis[:3, 3], float).copy())
        self._cov.append(np.asarray(cov_vis, float).copy())
        self._t.append((int(t0_ns), int(t1_ns)))
        while len(self._pre) > 2 and self.span_s > self.max_window_s + 1e-9:
            for lst in (self._rot, self._trans, self._cov, self._pre, self._t):  # type: ignore[attr-defined]
                lst.pop(0)
        self.newest_translation = None
        if self.span_s < self.window_s - 1e-6 or len(self._pre) < 2:
            if self.smooth_min_intervals and len(self._pre) >= max(self.smooth_min_intervals, 2):
                self.newest_translation = self._provisional()
            return None
        return self._solve()

    def _arrays(self) -> dict[str, Any]:
        dR, al, be, dt, cov = (np.array([p[i] for p in self._pre]) for i in range(5))
        return dict(R_ck_ck1=np.array(self._rot), p_ck_ck1=np.array(self._trans), delta_R=dR, alpha=al, beta=be,
                    dt=dt, T_cb=self.T_cb, pose_cov=np.array(self._cov), imu_cov=cov)

    def _newest_from(self, res: AlignmentResult, args: dict[str, Any]) -> np.ndarray | None:
        """The newest interval's translation as the solve's model has it (``imu.alignment.model_translations``):
        the window's visual translations smoothed through the IMU, from past frames only."""
        p = model_translations(res, args["delta_R"], args["alpha"], self.T_cb, args["dt"])[-1]
        return p if np.isfinite(p).all() else None

    def _provisional(self) -> np.ndarray | None:
        """A solve of the window so far (not yet ``window_s``), whatever its conditioning: only the newest
        interval's translation is taken from it, never the start."""
        args = self._arrays()
        try:
            res = align_visual_inertial(**args, fix_scale=1.0 if self.fix_scale is None else self.fix_scale,
                                        min_condition=0.0)
        except (np.linalg.LinAlgError, ValueError):
            return None
        return self._newest_from(res, args)

    def _solve(self) -> InitOutcome | None:
        args = self._arrays()
        dR, be, dt = args["delta_R"], args["beta"], args["dt"]
        self.attempts += 1
        res = align_visual_inertial(**args, fix_scale=self.fix_scale, min_condition=self.min_condition)
        self.last = res
        if self.smooth_min_intervals:  # a fixed-scale solve failing on its conditioning is the provisional one
            self.newest_translation = (self._newest_from(res, args) if res.ok or self.fix_scale is not None
                                       else self._provisional())
        if not res.ok:
            return None
        free = res if self.fix_scale is None else align_visual_inertial(**args, min_condition=0.0)
        stamps = np.array([self._t[0][0]] + [t1 for _, t1 in self._t], dtype=np.int64)
        outcome = InitOutcome(self.start_state(res, dR), res, free, len(self._pre), self.span_s, stamps, dR.copy(),
                              be.copy(), dt.copy(), rot=np.array(self._rot), trans=np.array(self._trans))
        self.clear()
        return outcome

    def start_state(self, res: AlignmentResult, delta_R: np.ndarray) -> CarriedState:
        """The filter's state at the window's last frame from a solve of it: ``v`` and ``g`` re-expressed
        there (``G_N = R_{c_N c_0}`` from the gyro chain ``delta_R`` (N, 3, 3) the solve used), their
        covariance from the solve (floored)."""
        R_cb = self.T_cb[:3, :3]
        R_c0_cN = np.eye(3)
        for k in range(delta_R.shape[0]):
            R_c0_cN = R_c0_cN @ (R_cb @ delta_R[k] @ R_cb.T)
        G_N = R_c0_cN.T
        cov_v = res.cov_v_ck[-1] + _MIN_VEL_VAR * np.eye(3)
        cov_g = G_N @ res.cov_g_c0 @ G_N.T + _MIN_GRAV_VAR * np.eye(3)
        return initial_state(res.v_ck[-1], G_N @ res.g_c0, 1.0, 1.0, self.p0_bias_gyro_var, self.p0_bias_accel_var,
                             cov_v=cov_v, cov_g=cov_g)


def refine_with_speeds(
    outcome: InitOutcome, T_cb: np.ndarray, speeds: np.ndarray, speed_var: np.ndarray,
    dir_std: float = 0.02, grav_prior_std: float = 1.0,
) -> CarriedState:
    """Re-solve the start's gravity and velocity with a speed sensor (GNSS ``|v|``) at the window's frames.

    On car-like motion the visual-inertial alignment cannot tell a forward acceleration from a
    pitch of gravity: the pose net's slowly varying scale error (docs/EKF.md, diagnosis) looks like
    an acceleration and tilts g by several degrees (measured 6.6 and 11 deg). With the speeds the
    along-track kinematics fix it. In c_0 axes, with ``B_k = sum_{j<k} R_c0_bj beta_j`` (the IMU's
    velocity preintegration) and ``t_k`` the time since frame 0, ``V_k = V_0 + B_k - g t_k``; the
    speeds give ``u_k^T V_k = s_k`` with ``u_k`` the alignment's velocity direction (the pose
    net's direction is good to ~1 %, its scale is not). Unknowns ``x = [V_0, g]``, weighted least
    squares with the speed rows (``speed_var``), the alignment's ``V_0`` across track
    (``dir_std`` relative) and its g (``grav_prior_std`` [m/s^2] per axis) as priors; g then goes back
    onto the 9.81 sphere. Returns the state at the window's last frame (v, g in c_N axes with the
    solve's covariance, biases as the alignment's).

    speeds, speed_var: (N+1,) [m/s], [(m/s)^2] at ``outcome.frame_stamps_ns``.
    """
    from dynadepth_core.conventions import GRAVITY_M_S2

    R_cb = T_cb[:3, :3]
    n = outcome.dt.shape[0]
    R_c0_ck = [np.eye(3)]
    for k in range(n):
        R_c0_ck.append(R_c0_ck[-1] @ (R_cb @ outcome.delta_R[k] @ R_cb.T))
    B = [np.zeros(3)]
    for k in range(n):
        B.append(B[-1] + R_c0_ck[k] @ R_cb @ outcome.beta[k])
    t = np.concatenate([[0.0], np.cumsum(outcome.dt)])
    V = np.array([R_c0_ck[k] @ outcome.fixed.v_ck[k] for k in range(n + 1)])
    u = V / np.maximum(np.linalg.norm(V, axis=1, keepdims=True), 1e-9)
    rows, rhs, w = [], [], []
    for k in range(n + 1):  # u_k^T (V_0 - g t_k) = s_k - u_k^T B_k
        rows.append(np.concatenate([u[k], -t[k] * u[k]]))
        rhs.append(speeds[k] - u[k] @ B[k])
        w.append(1.0 / max(float(speed_var[k]), 1e-8))
    s0 = float(np.linalg.norm(V[0]))
    for e in np.eye(3):  # V_0 across its direction, from the alignment
        e_perp = e - (e @ u[0]) * u[0]
        if np.linalg.norm(e_perp) > 1e-6:
            rows.append(np.concatenate([e_perp, np.zeros(3)]))
            rhs.append(e_perp @ V[0])
            w.append(1.0 / (dir_std * max(s0, 1.0)) ** 2)
    for e in np.eye(3):  # the alignment's gravity, loosely
        rows.append(np.concatenate([np.zeros(3), e]))
        rhs.append(e @ outcome.fixed.g_c0)
        w.append(1.0 / grav_prior_std**2)
    A, b, W = np.array(rows), np.array(rhs), np.array(w)
    N = A.T @ (A * W[:, None])
    cov = np.linalg.inv(N)
    x = cov @ (A.T @ (W * b))
    g = x[3:] / np.linalg.norm(x[3:]) * GRAVITY_M_S2
    v_c0 = x[:3] + B[n] - g * t[n]
    J = np.hstack([np.eye(3), -t[n] * np.eye(3)])
    R_cN_c0 = R_c0_ck[n].T
    cov_v = R_cN_c0 @ (J @ cov @ J.T) @ R_cN_c0.T + _MIN_VEL_VAR * np.eye(3)
    cov_g = R_cN_c0 @ cov[3:, 3:] @ R_cN_c0.T + _MIN_GRAV_VAR * np.eye(3)
    st = outcome.state
    return CarriedState(
        _block_p(st.P0, cov_v, cov_g), R_cN_c0 @ v_c0, R_cN_c0 @ g, st.bias_gyro.copy(), st.bias_accel.copy()
    )


def _block_p(P0: np.ndarray, cov_v: np.ndarray, cov_g: np.ndarray) -> np.ndarray:
    P = np.array(P0, dtype=np.float64, copy=True)
    P[6:9, :] = 0.0
    P[:, 6:9] = 0.0
    P[9:12, :] = 0.0
    P[:, 9:12] = 0.0
    P[6:9, 6:9] = 0.5 * (cov_v + cov_v.T)
    P[9:12, 9:12] = 0.5 * (cov_g + cov_g.T)
    return P
