"""The recursive EKF state the estimator carries from frame to frame, and one fusion step.

Per frame interval [t_k, t_k+1] the camera-centric EKF (:func:`dynadepth_core.ekf.run_filter`,
paper Sec. 3.2) starts at ``R_ck_bk = R_cb`` with zero pose error, propagates over the IMU
samples and is updated with the pose net's ``T_ck_ck1``. What survives the interval - v and g
re-expressed in c_k+1, the biases and their covariance (``FusionResult.P_next``) - is the state
carried here (DESIGN.md section 5, "recursive mode").

Initialisation (docs/ESTIMATOR.md): on the first IMU-covered pair after a (re)start either
``nets`` - v and g from the velocity/gravity nets on that pair (the paper's M_v, M_g) - or
``static`` - the rig is at rest: v = 0 and g = R_cb * mean accelerometer reading (a resting IMU
measures +g on its up axis). The filter runs on the CPU in float64 (18x18 matrices: a GPU would
only add synchronisation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.ekf import EkfConfig, run_filter
from dynadepth_core.estimator.fast_ekf import fast_fuse
from dynadepth_core.imu import slice_interval
from dynadepth_core.imu.types import ImuNoise

_F64 = torch.float64


@dataclass
class CarriedState:
    """Filter state at the start of an interval, in c_k axes (float64 numpy).

    v_ck (3,) IMU velocity [m/s]; g_ck (3,) gravity pointing up [m/s^2]; bias_gyro (3,) rad/s,
    bias_accel (3,) m/s^2 (IMU frame); P (18, 18) error covariance (pose block zero).
    """

    v_ck: np.ndarray
    g_ck: np.ndarray
    bias_gyro: np.ndarray
    bias_accel: np.ndarray
    P: np.ndarray


@dataclass
class FusedStep:
    """One fused interval (float64 numpy)."""

    T_ck_ck1: np.ndarray
    cov_ck_ck1: np.ndarray
    T_ck_ck1_prior: np.ndarray
    gain_norm: float
    nis: float
    next_state: CarriedState


def initial_state(
    v_ck: np.ndarray, g_ck: np.ndarray, p0_vel_var: float, p0_grav_var: float, p0_bg_var: float, p0_ba_var: float
) -> CarriedState:
    """A fresh state with zero biases and the diagonal initial covariance of the config."""
    diag = np.repeat([0.0, 0.0, p0_vel_var, p0_grav_var, p0_bg_var, p0_ba_var], 3)
    return CarriedState(np.asarray(v_ck, float), np.asarray(g_ck, float), np.zeros(3), np.zeros(3), np.diag(diag))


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
    """Samples of [t0, t1] with linearly interpolated endpoints (numpy twin of ``imu.slice_interval``).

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


def fuse_step_fast(
    state: CarriedState,
    stamps_ns: np.ndarray,
    gyro: np.ndarray,
    accel: np.ndarray,
    t0_ns: int,
    t1_ns: int,
    T_cb: np.ndarray,
    meas_phi: np.ndarray,
    meas_p: np.ndarray,
    meas_cov: np.ndarray,
    noise: ImuNoise,
    ekf_config: EkfConfig,
) -> FusedStep:
    """:func:`fuse_step` on the numpy hot path (:mod:`.fast_ekf`), same inputs, same result."""
    s, g, a = interval_samples(stamps_ns, gyro, accel, t0_ns, t1_ns)
    r = fast_fuse(s, g, a, T_cb, state.v_ck, state.g_ck, state.bias_gyro, state.bias_accel, state.P, noise,
                  meas_phi, meas_p, meas_cov, jitter=ekf_config.jitter_for(torch.float64),
                  qd_rule=getattr(ekf_config, "qd_rule", "midpoint"))
    return FusedStep(
        T_ck_ck1=r.T_ck_ck1, cov_ck_ck1=r.cov_pose, T_ck_ck1_prior=r.T_ck_ck1_prior, gain_norm=r.gain_norm,
        nis=r.nis, next_state=CarriedState(r.v_ck1, r.g_ck1, r.bias_gyro, r.bias_accel, r.P_next),
    )


def fuse_step(
    state: CarriedState,
    stamps_ns: np.ndarray,
    gyro: np.ndarray,
    accel: np.ndarray,
    t0_ns: int,
    t1_ns: int,
    T_cb: torch.Tensor,
    meas_phi: np.ndarray,
    meas_p: np.ndarray,
    meas_cov: np.ndarray,
    noise: ImuNoise,
    ekf_config: EkfConfig,
) -> FusedStep:
    """Propagate over the IMU window [t0, t1] (IMU clock) and update with the pose-net measurement,
    with the reference torch filter (``ekf.run_filter``; ``EstimatorConfig.ekf_backend='torch'``).

    stamps_ns (M,) int64 bracketing [t0, t1]; gyro, accel (M, 3); T_cb (4, 4) float64 tensor;
    meas_phi, meas_p (3,), meas_cov (6, 6) [rot, trans].
    """
    interval = slice_interval(
        torch.from_numpy(stamps_ns), torch.from_numpy(gyro), torch.from_numpy(accel), t0_ns, t1_ns
    )

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))[None]

    res = run_filter(
        interval, T_cb[None], t(state.v_ck), t(state.g_ck), noise, t(meas_phi), t(meas_p), t(meas_cov),
        P0=t(state.P), bias_gyro=t(state.bias_gyro), bias_accel=t(state.bias_accel), config=ekf_config,
    )

    def n(x: torch.Tensor) -> np.ndarray:
        return x[0].detach().numpy().astype(np.float64, copy=True)

    nxt = CarriedState(n(res.v_ck1), n(res.g_ck1), n(res.bias_gyro), n(res.bias_accel), n(res.P_next))
    return FusedStep(
        T_ck_ck1=n(res.T_ck_ck1),
        cov_ck_ck1=n(res.cov_pose),
        T_ck_ck1_prior=n(res.T_ck_ck1_prior),
        gain_norm=float(res.gain_norm[0]),
        nis=float(res.nis[0]),
        next_state=nxt,
    )


def carry_without_imu(
    state: CarriedState, T_ck_ck1: np.ndarray, dt_s: float, p0: CarriedState
) -> CarriedState:
    """State for the next interval after a vision-only frame (no IMU to propagate with).

    Gravity is rotated into c_k+1 with the pose net's rotation; velocity is taken from the pose
    net's translation over dt (camera velocity, the lever-arm term omega x p_bc neglected), both in
    c_k+1 axes; the covariance restarts from the initial one (``p0.P``) since no filter ran.
    """
    R_ck1_ck = T_ck_ck1[:3, :3].T
    v = R_ck1_ck @ (T_ck_ck1[:3, 3] / max(dt_s, 1e-6))
    return CarriedState(v, R_ck1_ck @ state.g_ck, state.bias_gyro.copy(), state.bias_accel.copy(), p0.P.copy())
