"""The node's hot path of the camera-centric EKF: one recursive step in plain float64 numpy.

:func:`dynadepth_core.ekf.run_filter` is the batched, differentiable torch implementation used in
training; for a single interval its per-sample torch dispatch costs ~1 ms per IMU sample on this
CPU (30+ ms per frame at 1 kHz), far over the 5 ms budget of issue #9. This module computes the
*same* equations (paper Sec. 3.2, as written in ``dynadepth_core/ekf/propagation.py`` and
``update.py``) with numpy on (18, 18) arrays - tens of microseconds per sample - and a test checks
it against ``run_filter`` to 1e-9. Keep the two in step when either changes.

Propagation per IMU step (midpoint rule of DESIGN.md section 5, F at the step's midpoint):
``Phi = I + F dt + F^2 dt^2 / 2``, ``P <- Phi P Phi^T + Q_d`` with ``Q_d = Phi' G Q_c G^T Phi'^T dt``,
``Phi'`` at dt/2 (``qd_rule="midpoint"``) or at dt (``"paper"``) as ``ekf.EkfConfig.qd_rule``. Update with the pose-net
measurement ``xi = [Log R_ck_ck1, p_ck_ck1]``: ``h`` and ``H`` of the paper (H with
``J_l(-phi)^-1 = J_r(phi)^-1``), the innovation covariance normalised by its diagonal before the
Cholesky factorisation, Joseph-form posterior, correction injected as ``R <- R Exp(dphi)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dynadepth_core.imu.types import ImuNoise

_I3 = np.eye(3)
_I18 = np.eye(18)
_PHI, _P, _V, _G, _BG, _BA = (slice(3 * i, 3 * i + 3) for i in range(6))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, (3,) -> (3, 3), with the Taylor form near zero."""
    th2 = float(phi @ phi)
    K = _skew(phi)
    if th2 < 1e-8:
        return _I3 + K + 0.5 * (K @ K)
    th = math.sqrt(th2)
    return _I3 + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / th2) * (K @ K)


def _skew_batch(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices."""
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def _exp_batch(phi: np.ndarray) -> np.ndarray:
    """Rodrigues for (N, 3) -> (N, 3, 3); second-order Taylor coefficients for tiny angles."""
    th2 = np.einsum("ni,ni->n", phi, phi)
    th = np.sqrt(th2)
    small = th2 < 1e-8
    safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = _skew_batch(phi)
    return _I3 + a[:, None, None] * K + b[:, None, None] * (K @ K)


def _log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (3, 3) (inter-frame rotations: far from pi)."""
    cos = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    th = math.acos(cos)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * w
    return (th / (2.0 * math.sin(th))) * w


def _right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """``J_r(phi)^-1 = I + K/2 + (1/th^2 - (1 + cos th) / (2 th sin th)) K^2`` with ``K = [phi]x``."""
    th2 = float(phi @ phi)
    K = _skew(phi)
    if th2 < 1e-8:
        return _I3 + 0.5 * K + (K @ K) / 12.0
    th = math.sqrt(th2)
    c = 1.0 / th2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    return _I3 + 0.5 * K + c * (K @ K)


@dataclass
class FastStep:
    """Result of :func:`fast_fuse` (float64 numpy), fields as in ``ekf.FusionResult`` for B = 1."""

    T_ck_ck1: np.ndarray
    cov_pose: np.ndarray
    T_ck_ck1_prior: np.ndarray
    v_ck1: np.ndarray
    g_ck1: np.ndarray
    bias_gyro: np.ndarray
    bias_accel: np.ndarray
    P_next: np.ndarray
    gain_norm: float
    nis: float


def _q_diag(noise: ImuNoise) -> np.ndarray:
    """``diag(G Q_c G^T)`` (18,), as ``ekf.config.noise_diagonal``."""
    per_block = [noise.gyro_noise**2, 0.0, noise.accel_noise**2, 0.0, noise.gyro_bias_rw**2, noise.accel_bias_rw**2]
    return np.repeat(per_block, 3)


def _h_and_H(R: np.ndarray, p: np.ndarray, R_cb: np.ndarray, p_bc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measurement model ``h(x)`` (6,) and Jacobian ``H`` (6, 18) at the IMU pose (R, p) in c_k."""
    R_bc = R_cb.T
    phi = _log(R @ R_bc)
    h = np.concatenate([phi, R @ p_bc + p])
    H = np.zeros((6, 18))
    H[0:3, _PHI] = _right_jacobian_inv(phi) @ R_cb
    H[3:6, _PHI] = -R @ _skew(p_bc)
    H[3:6, _P] = _I3
    return h, H


def _pose(R: np.ndarray, p: np.ndarray, R_cb: np.ndarray, p_bc: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R @ R_cb.T
    T[:3, 3] = R @ p_bc + p
    return T


def fast_fuse(
    stamps_ns: np.ndarray, gyro: np.ndarray, accel: np.ndarray, T_cb: np.ndarray, v_ck: np.ndarray,
    g_ck: np.ndarray, bias_gyro: np.ndarray, bias_accel: np.ndarray, P0: np.ndarray, noise: ImuNoise,
    meas_phi: np.ndarray, meas_p: np.ndarray, meas_cov: np.ndarray, jitter: float = 1e-10,
    qd_rule: str = "midpoint",
) -> FastStep:
    """One interval: samples with stamps (N,) int ns exactly spanning [t_k, t_k+1] (endpoints already
    interpolated, as ``imu.slice_interval`` returns them), gyro/accel (N, 3); state at t_k in c_k
    (v_ck, g_ck (3,), biases (3,), P0 (18, 18)); measurement phi, p (3,), cov (6, 6) [rot, trans]."""
    R_cb, p_cb = T_cb[:3, :3], T_cb[:3, 3]
    R_bc = R_cb.T
    p_bc = -R_bc @ p_cb
    if len(stamps_ns) < 2:
        raise ValueError("fast_fuse needs at least the two interval endpoints")
    dts = np.diff(stamps_ns).astype(np.float64) * 1e-9  # (N-1,)
    q = _q_diag(noise)
    g = np.asarray(g_ck, float)
    bg, ba = np.asarray(bias_gyro, float), np.asarray(bias_accel, float)
    n = dts.shape[0]
    # Everything that does not depend on P is computed for all steps at once (no per-sample numpy
    # dispatch): step rotations, the nominal rotation chain, then every Phi in one batch.
    a_c = np.asarray(accel, float) - ba  # (N, 3) bias-corrected specific force
    omega = 0.5 * (gyro[:-1] + gyro[1:]) - bg  # (N-1, 3) midpoint rates
    rot_vec = omega * dts[:, None]
    E_full, E_half = _exp_batch(rot_vec), _exp_batch(0.5 * rot_vec)
    R_all = np.empty((n + 1, 3, 3))
    R_all[0] = R_cb
    for i in range(n):  # the only sequential part of the nominal state: 3x3 products
        R_all[i + 1] = R_all[i] @ E_full[i]
    R_prev = R_all[:-1]
    R_mid = R_prev @ E_half
    a_mid = 0.5 * (a_c[:-1] + a_c[1:])
    F = np.zeros((n, 18, 18))
    F[:, _PHI, _PHI] = -_skew_batch(omega)
    F[:, _PHI, _BG] = -_I3
    F[:, _P, _V] = _I3
    F[:, _V, _PHI] = -R_mid @ _skew_batch(a_mid)
    F[:, _V, _G] = -_I3
    F[:, _V, _BA] = -R_mid
    Fdt = F * dts[:, None, None]
    Phi = _I18 + Fdt + 0.5 * (Fdt @ Fdt)
    Phi_T = Phi.transpose(0, 2, 1)
    # Q_d = int_0^dt Phi(s) G Q_c G^T Phi(s)^T ds with Phi at s = dt/2 ("midpoint", the ekf
    # package's default) or at s = dt (the paper's rule), as EkfConfig.qd_rule.
    if qd_rule == "paper":
        Phi_q = Phi
    else:
        Fh = 0.5 * Fdt
        Phi_q = _I18 + Fh + 0.5 * (Fh @ Fh)
    Q_d = (Phi_q * q) @ Phi_q.transpose(0, 2, 1) * dts[:, None, None]
    P = np.array(P0, dtype=np.float64)
    for i in range(n):  # P <- Phi P Phi^T + Q_d
        P = Phi[i] @ P @ Phi_T[i] + Q_d[i]
    # Nominal midpoint rule in c_k (gravity enters as -g), vectorised with cumulative sums.
    Ra = np.einsum("nij,nj->ni", R_all, a_c)  # (N, 3)
    acc_ck = 0.5 * (Ra[:-1] + Ra[1:]) - g  # (N-1, 3)
    dv = acc_ck * dts[:, None]
    v_before = np.asarray(v_ck, float) + np.concatenate([np.zeros((1, 3)), np.cumsum(dv, 0)[:-1]])
    v = np.asarray(v_ck, float) + dv.sum(0)
    p = p_cb + (v_before * dts[:, None] + 0.5 * acc_ck * (dts * dts)[:, None]).sum(0)
    R = R_all[-1]
    P = 0.5 * (P + P.T)
    T_prior = _pose(R, p, R_cb, p_bc)

    # Update (paper Eq. ekf_update_0-1) with the normalised-Cholesky solve of ekf/update.py.
    h, H = _h_and_H(R, p, R_cb, p_bc)
    innovation = np.concatenate([meas_phi, meas_p]) - h
    Gamma = 0.5 * (meas_cov + meas_cov.T)
    HP = H @ P
    S = HP @ H.T + Gamma
    S = 0.5 * (S + S.T)
    d = np.maximum(np.sqrt(np.maximum(np.diag(S), 0.0)), 1e-150)
    S_n = S / np.outer(d, d) + jitter * np.eye(6)
    try:
        L = np.linalg.cholesky(S_n)
    except np.linalg.LinAlgError:
        L = np.linalg.cholesky(S_n + 1e-3 * np.eye(6))
    # K^T = S^-1 H P = D^-1 S_n^-1 D^-1 H P
    Kt = np.linalg.solve(L.T, np.linalg.solve(L, HP / d[:, None])) / d[:, None]
    K = Kt.T
    dx = K @ innovation
    white = np.linalg.solve(L, innovation / d)
    nis = float(white @ white)
    A = _I18 - K @ H
    P_post = A @ P @ A.T + K @ Gamma @ Kt
    P_post = 0.5 * (P_post + P_post.T)
    gain_norm = float(np.linalg.norm(H @ K) / math.sqrt(6.0))

    R = R @ _exp(dx[_PHI])
    p = p + dx[_P]
    v = v + dx[_V]
    g = g + dx[_G]
    bg, ba = bg + dx[_BG], ba + dx[_BA]
    _, H_post = _h_and_H(R, p, R_cb, p_bc)
    cov_pose = H_post @ P_post @ H_post.T
    T_post = _pose(R, p, R_cb, p_bc)
    R_ck1_ck = T_post[:3, :3].T
    v1, g1 = R_ck1_ck @ v, R_ck1_ck @ g

    # Carry to the next interval (ekf.fusion.carry_covariance): v, g re-expressed in c_k+1.
    J = np.zeros((18, 18))
    J[_V, _PHI] = _skew(v1) @ R_cb
    J[_V, _V] = R_ck1_ck
    J[_G, _PHI] = _skew(g1) @ R_cb
    J[_G, _G] = R_ck1_ck
    J[_BG, _BG] = _I3
    J[_BA, _BA] = _I3
    P_next = J @ P_post @ J.T
    return FastStep(
        T_ck_ck1=T_post, cov_pose=0.5 * (cov_pose + cov_pose.T), T_ck_ck1_prior=T_prior, v_ck1=v1, g_ck1=g1,
        bias_gyro=bg, bias_accel=ba, P_next=0.5 * (P_next + P_next.T), gain_norm=gain_norm, nis=nis,
    )
