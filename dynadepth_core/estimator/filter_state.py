"""The recursive EKF state the estimator carries from frame to frame, and one fusion step.

Per frame interval [t_k, t_k+1] the camera-centric EKF (:mod:`dynadepth_core.ekf`, paper Sec. 3.2)
starts at ``R_ck_bk = R_cb`` with zero pose error, propagates over the IMU samples and is updated
with the pose net's ``T_ck_ck1``. What survives the interval - v and g re-expressed in c_k+1, the
biases and their covariance (``FusionResult.P_next``) - is the :class:`dynadepth_core.ekf.CarriedState`
carried here (DESIGN.md section 5, "recursive mode"), held as float64 numpy arrays.

There is one filter implementation: ``ekf_backend="numpy"`` (default) runs it on the numpy back
end (``ekf.run_filter_numpy``, ~1 ms per frame), ``"torch"`` on torch (``ekf.run_filter``, the code
training runs; same numbers to 1e-12, ~10x slower per frame).

Initialisation (docs/ESTIMATOR.md): ``alignment`` (default; visual-inertial alignment of the first
~1 s, :mod:`.vi_init`), ``nets`` (the velocity/gravity nets on the first pair; only for models whose
M_v/M_g were trained from sensors) or ``static`` (v = 0, g = R_cb * mean accelerometer reading).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.ekf import CarriedState, EkfConfig, FusionResult, VelocityAiding, run_filter, run_filter_numpy
from dynadepth_core.imu import slice_interval
from dynadepth_core.imu.types import ImuNoise

__all__ = [
    "Aiding", "CarriedState", "FusedStep", "carry_without_imu", "fuse_step", "initial_state", "insert_sample",
    "interval_samples", "static_gravity_c",
]


@dataclass
class Aiding:
    """Velocity aiding of one interval (:class:`dynadepth_core.ekf.VelocityAiding` in estimator terms).

    speed [m/s], speed_var [(m/s)^2], speed_t_ns: when it was measured (IMU clock, inside the
    interval) or speed None; speed_gate: chi^2 (1 dof) or None; vertical_speed [m/s] (up, same time)
    and vertical_var, or None; R_base_b (3, 3) and
    nonholonomic_var [(m/s)^2] for the no-side-slip pseudo-measurement, or R_base_b None;
    nonholonomic_vertical_var: its vertical axis's own (None: nonholonomic_var).
    """

    speed: float | None = None
    speed_var: float = 0.0
    speed_t_ns: int = 0
    speed_gate: float | None = None
    vertical_speed: float | None = None
    vertical_var: float = 0.0
    R_base_b: np.ndarray | None = None
    nonholonomic_var: float = 0.01
    nonholonomic_vertical_var: float | None = None


@dataclass
class FusedStep:
    """One interval through the filter (float64 numpy). ``accepted``: the pose-net update was used
    (False: propagation only, or rejected by the NIS gate). ``innovation`` (6,): the pose net's
    ``[phi, p]`` minus the IMU prediction's (NaN without a measurement)."""

    T_ck_ck1: np.ndarray
    cov_ck_ck1: np.ndarray
    T_ck_ck1_prior: np.ndarray
    cov_ck_ck1_prior: np.ndarray
    gain_norm: float
    nis: float
    accepted: bool
    next_state: CarriedState
    speed_nis: float = float("nan")
    speed_accepted: bool = False
    innovation: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))


def initial_state(
    v_ck: np.ndarray, g_ck: np.ndarray, p0_vel_var: float, p0_grav_var: float, p0_bg_var: float, p0_ba_var: float,
    cov_v: np.ndarray | None = None, cov_g: np.ndarray | None = None,
) -> CarriedState:
    """A fresh state with zero biases; diagonal covariance from the config, or the given 3x3
    velocity/gravity covariances (e.g. the alignment's) in place of those blocks."""
    P = np.diag(np.repeat([0.0, 0.0, p0_vel_var, p0_grav_var, p0_bg_var, p0_ba_var], 3))
    if cov_v is not None:
        P[6:9, 6:9] = 0.5 * (cov_v + cov_v.T)
    if cov_g is not None:
        P[9:12, 9:12] = 0.5 * (cov_g + cov_g.T)
    return CarriedState(P, np.asarray(v_ck, float).copy(), np.asarray(g_ck, float).copy(), np.zeros(3), np.zeros(3))


def static_gravity_c(mean_accel_b: np.ndarray, T_cb: np.ndarray) -> np.ndarray:
    """Gravity (up) in camera axes from a resting accelerometer reading: ``g_c = R_cb a_m``, |g| normalised."""
    g_b = np.asarray(mean_accel_b, dtype=np.float64)
    n = np.linalg.norm(g_b)
    if n > 1e-6:
        g_b = g_b / n * GRAVITY_M_S2
    return T_cb[:3, :3] @ g_b


def interval_samples(
    stamps_ns: np.ndarray, gyro: np.ndarray, accel: np.ndarray, t0_ns: int, t1_ns: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of [t0, t1] with linearly interpolated endpoints (numpy form of ``imu.slice_interval``).

    Input: samples bracketing the interval, stamps (M,) sorted. Output: stamps (N,) starting at t0
    and ending at t1, gyro/accel (N, 3).
    """
    inside = (stamps_ns > t0_ns) & (stamps_ns < t1_ns)
    ends = np.array([t0_ns, t1_ns], dtype=np.int64)
    rel = (stamps_ns - stamps_ns[0]).astype(np.float64)
    ends_rel = (ends - stamps_ns[0]).astype(np.float64)

    def interp(x: np.ndarray) -> np.ndarray:
        e = np.stack([np.interp(ends_rel, rel, x[:, j]) for j in range(3)], axis=1)
        return np.concatenate([e[:1], x[inside], e[1:]])

    return np.concatenate([ends[:1], stamps_ns[inside], ends[1:]]), interp(gyro), interp(accel)


def _step(res: FusionResult) -> FusedStep:
    def n(x: object) -> np.ndarray:
        if isinstance(x, torch.Tensor):
            return x[0].detach().numpy().astype(np.float64, copy=True)
        return np.array(x[0], dtype=np.float64)  # type: ignore[index]

    accepted = res.accepted[0] if res.accepted is not None else True
    speed_nis = float("nan") if res.speed_nis is None else float(res.speed_nis[0])
    speed_ok = False if res.speed_accepted is None else bool(res.speed_accepted[0])
    return FusedStep(
        T_ck_ck1=n(res.T_ck_ck1), cov_ck_ck1=n(res.cov_pose), T_ck_ck1_prior=n(res.T_ck_ck1_prior),
        cov_ck_ck1_prior=n(res.cov_pose_prior), gain_norm=float(res.gain_norm[0]), nis=float(res.nis[0]),
        accepted=bool(accepted),
        next_state=CarriedState(n(res.P_next), n(res.v_ck1), n(res.g_ck1), n(res.bias_gyro), n(res.bias_accel)),
        speed_nis=speed_nis, speed_accepted=speed_ok, innovation=n(res.innovation),
    )


def insert_sample(
    stamps_ns: np.ndarray, gyro: np.ndarray, accel: np.ndarray, t_ns: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The IMU window with a linearly interpolated sample at ``t_ns`` (unchanged if one is there).

    stamps (M,) sorted int64 bracketing t; gyro, accel (M, 3). A measurement read between IMU samples
    (a GNSS epoch) then has a sample of its own, at which the filter's nominal velocity is known.
    """
    pos = int(np.searchsorted(stamps_ns, t_ns))
    if pos < len(stamps_ns) and int(stamps_ns[pos]) == int(t_ns):
        return stamps_ns, gyro, accel
    rel = (stamps_ns - stamps_ns[0]).astype(np.float64)
    x = float(t_ns - stamps_ns[0])
    g_t = np.array([np.interp(x, rel, gyro[:, j]) for j in range(3)])
    a_t = np.array([np.interp(x, rel, accel[:, j]) for j in range(3)])
    return (np.insert(stamps_ns, pos, np.int64(t_ns)), np.insert(gyro, pos, g_t, axis=0),
            np.insert(accel, pos, a_t, axis=0))


def fuse_step(
    state: CarriedState,
    stamps_ns: np.ndarray,
    gyro: np.ndarray,
    accel: np.ndarray,
    t0_ns: int,
    t1_ns: int,
    T_cb: np.ndarray,
    meas_phi: np.ndarray | None,
    meas_p: np.ndarray | None,
    meas_cov: np.ndarray | None,
    noise: ImuNoise,
    ekf_config: EkfConfig,
    backend: str = "numpy",
    gate_nis: float | None = None,
    aiding: Aiding | None = None,
) -> FusedStep:
    """Propagate over the IMU window [t0, t1] (IMU clock) and update with the pose-net measurement
    (all three ``meas_*`` None: IMU only), then with the velocity ``aiding`` (GNSS speed,
    no-side-slip) if given, on the ``numpy`` or ``torch`` back end of the one EKF.

    stamps_ns (M,) int64 bracketing [t0, t1]; gyro, accel (M, 3); T_cb (4, 4); meas_phi, meas_p (3,),
    meas_cov (6, 6) [rot, trans]; gate_nis: chi^2 (6 dof) gate on the update, None = never gate.
    """
    aid = None
    if aiding is not None and (aiding.speed is not None or aiding.R_base_b is not None):
        index, tau = np.zeros(1, np.int64), np.zeros(1)
        if aiding.speed is not None:
            t_m = min(max(int(aiding.speed_t_ns), int(t0_ns) + 1), int(t1_ns))
            stamps_ns, gyro, accel = insert_sample(stamps_ns, gyro, accel, t_m)
            inside = stamps_ns[(stamps_ns > t0_ns) & (stamps_ns < t1_ns)]
            index[0] = 1 + int(np.count_nonzero(inside < t_m)) if t_m < t1_ns else len(inside) + 1
            tau[0] = (int(t1_ns) - t_m) * 1e-9
        aid = VelocityAiding(
            speed=None if aiding.speed is None else np.array([aiding.speed]),
            speed_var=np.array([aiding.speed_var]), speed_index=index, speed_tau_s=tau,
            speed_gate=aiding.speed_gate,
            vertical_speed=None if aiding.vertical_speed is None else np.array([aiding.vertical_speed]),
            vertical_var=np.array([aiding.vertical_var]),
            R_base_b=aiding.R_base_b, nonholonomic_var=aiding.nonholonomic_var,
            nonholonomic_vertical_var=aiding.nonholonomic_vertical_var,
        )
    if backend == "numpy":
        s, g, a = interval_samples(stamps_ns, gyro, accel, t0_ns, t1_ns)
        res = run_filter_numpy(s, g, a, T_cb, state.v_ck, state.g_ck, noise, meas_phi, meas_p, meas_cov,
                               P0=state.P0, bias_gyro=state.bias_gyro, bias_accel=state.bias_accel,
                               config=ekf_config, gate_nis=gate_nis, aiding=aid)
        return _step(res)
    interval = slice_interval(
        torch.from_numpy(stamps_ns), torch.from_numpy(gyro), torch.from_numpy(accel), t0_ns, t1_ns
    )

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))[None]

    def opt(x: np.ndarray | None) -> torch.Tensor | None:
        return None if x is None else t(x)

    aid_t = None
    if aid is not None:
        aid_t = VelocityAiding(
            speed=None if aid.speed is None else torch.from_numpy(aid.speed),
            speed_var=torch.from_numpy(aid.speed_var), speed_index=torch.from_numpy(aid.speed_index),
            speed_tau_s=torch.from_numpy(aid.speed_tau_s), speed_gate=aid.speed_gate,
            vertical_speed=None if aid.vertical_speed is None else torch.from_numpy(aid.vertical_speed),
            vertical_var=None if aid.vertical_var is None else torch.from_numpy(aid.vertical_var),
            R_base_b=None if aid.R_base_b is None else t(aid.R_base_b), nonholonomic_var=aid.nonholonomic_var,
            nonholonomic_vertical_var=aid.nonholonomic_vertical_var,
        )
    res = run_filter(
        interval, torch.from_numpy(np.ascontiguousarray(T_cb, dtype=np.float64)), t(state.v_ck), t(state.g_ck),
        noise, opt(meas_phi), opt(meas_p), opt(meas_cov), P0=t(state.P0), bias_gyro=t(state.bias_gyro),
        bias_accel=t(state.bias_accel), config=ekf_config, gate_nis=gate_nis, aiding=aid_t,
    )
    return _step(res)


def carry_without_imu(
    state: CarriedState, T_ck_ck1: np.ndarray, dt_s: float, p0: CarriedState
) -> CarriedState:
    """State for the next interval after a vision-only frame (no IMU to propagate with).

    Gravity is rotated into c_k+1 with the pose net's rotation; velocity is taken from the pose
    net's translation over dt (camera velocity, the lever-arm term omega x p_bc neglected), both in
    c_k+1 axes; the covariance restarts from the initial one (``p0.P0``) since no filter ran.
    """
    R_ck1_ck = T_ck_ck1[:3, :3].T
    v = R_ck1_ck @ (T_ck_ck1[:3, 3] / max(dt_s, 1e-6))
    return CarriedState(p0.P0.copy(), v, R_ck1_ck @ state.g_ck, state.bias_gyro.copy(), state.bias_accel.copy())
