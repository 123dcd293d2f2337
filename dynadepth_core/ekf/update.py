"""EKF update with a relative-pose measurement (paper Sec. 3.2, Eq. for h and H).

Measurement ``xi = [phi~, p~]`` of ``T_ck_ck1`` (rotation vector ``phi~ = Log R_ck_ck1`` and
translation), with covariance ``Gamma (6,6)`` in those same coordinates. The model:

    h(x) = [Log(R_ck_bk1 R_bc), R_ck_bk1 p_bc + p_ck_bk1]

Linearised at the nominal state with the right perturbation ``R_ck_bk1 = R_bar Exp(dphi)``:
``R_bar Exp(dphi) R_bc = R_bar R_bc Exp(R_cb dphi)`` and ``Log(R Exp(e)) ~ Log(R) + J_r(phi)^-1 e``
with ``J_r(phi)^-1 = J_l(-phi)^-1``, so

    H = [[J_l(-phi_bar)^-1 R_cb, 0, 0, 0, 0, 0],
         [-R_bar [p_bc]x,        I, 0, 0, 0, 0]]

exactly the paper's H. The residual is the paper's vector difference ``xi - h(x_bar)``; it is valid
while the two rotation vectors are on the same side of the pi wrap, which inter-frame motion
(<< pi) always is.

Numerics: the innovation covariance ``S = H P H^T + Gamma`` is normalised by its diagonal
(``S_n = D^-1 S D^-1``) before a Cholesky factorisation with a small relative jitter, so tiny and
huge covariances factor alike; no explicit inverse is formed. The posterior uses the Joseph form
``(I - K H) P (I - K H)^T + K Gamma K^T``, symmetrised.
"""

from __future__ import annotations

from dataclasses import dataclass

from dynadepth_core.ekf.config import SL_G, SL_P, SL_PHI, SL_V, STATE_DIM
from dynadepth_core.ekf.errors import EkfError
from dynadepth_core.ekf.ops import TORCH, Array, LinAlgFailure, Ops

__all__ = ["UpdateResult", "measurement_jacobian", "measurement_model", "nonholonomic_model", "speed_model", "update",
           "vertical_speed_model"]


def measurement_model(
    R_ck_bt: Array, p_ck_bt: Array, R_bc: Array, p_bc: Array, ops: Ops = TORCH
) -> tuple[Array, Array]:
    """``h(x)``: relative camera pose from the IMU pose in c_k.

    R_ck_bt (B,3,3), p_ck_bt (B,3), R_bc (B,3,3), p_bc (B,3) -> (phi (B,3), p_ck_ck1 (B,3)).
    """
    phi = ops.so3_log(R_ck_bt @ R_bc)
    p = (R_ck_bt @ p_bc[..., None])[..., 0] + p_ck_bt
    return phi, p


def measurement_jacobian(phi: Array, R_ck_bt: Array, R_cb: Array, p_bc: Array, ops: Ops = TORCH) -> Array:
    """``H = d h / d dx`` (B,6,18) at rotation vector ``phi`` (B,3) of ``R_ck_ck1``."""
    batch = phi.shape[0]
    H = ops.zeros((batch, 6, STATE_DIM), phi)
    H[:, 0:3, SL_PHI] = ops.right_jacobian_inv(phi) @ R_cb
    H[:, 3:6, SL_PHI] = -R_ck_bt @ ops.skew(p_bc)
    H[:, 3:6, SL_P] = ops.eye(3, phi)
    return H


@dataclass
class UpdateResult:
    """dx (B,18) correction, P (B,18,18) posterior, innovation (B,6), nis (B,), gain_norm (B,)."""

    dx: Array
    P: Array
    innovation: Array
    nis: Array
    gain_norm: Array


def update(P: Array, H: Array, innovation: Array, meas_cov: Array, jitter: float, ops: Ops = TORCH) -> UpdateResult:
    """Kalman update (paper Eq. ekf_update_0-1). P (B,18,18), H (B,m,18), innovation (B,m), meas_cov (B,m,m)
    (m = 6 for the pose net; the velocity measurements of :func:`velocity_measurements` use m = 1, 2).

    ``gain_norm`` is ``||H K||_F / sqrt(6)``: the measurement-space gain ``H K = C (C + Gamma)^-1``
    (``C = H P H^T``) has eigenvalues in [0, 1), so this is about the fraction of the measurement
    the fused pose takes (0: ignored, 1: taken as is). It is detached (a diagnostic).
    """
    HP = H @ P  # (B,6,18)
    S = HP @ ops.swap(H) + meas_cov
    S = 0.5 * (S + ops.swap(S))
    # Floor for diagonal standard deviations: squares stay far above the dtype's smallest normal.
    d = ops.clamp_min(ops.sqrt(ops.clamp_min(ops.diagonal(S), 0.0)), ops.tiny(S))  # (B,6)
    S_n = S / (d[..., :, None] * d[..., None, :]) + jitter * ops.eye(S.shape[-1], S)
    L, failed = ops.cholesky_ex(S_n)
    if failed:
        # Indefinite (e.g. a non-PSD Gamma): retry the failing items with a jitter that dominates.
        try:
            L = ops.cholesky_retry(S_n, 1e-3)
        except LinAlgFailure as err:
            raise EkfError(
                "innovation covariance H P H^T + meas_cov is not positive definite: pass a symmetric "
                "positive (semi-)definite meas_cov (B,6,6), e.g. diag(exp(log_var)) from the pose net"
            ) from err
    # K^T = S^-1 H P = D^-1 S_n^-1 D^-1 H P.
    Kt = ops.cholesky_solve(HP / d[..., :, None], L) / d[..., :, None]  # (B,6,18)
    K = ops.swap(Kt)
    dx = (K @ innovation[..., None])[..., 0]
    white = ops.solve_lower(L, (innovation / d)[..., None])[..., 0]
    nis = (white * white).sum(-1)
    A = ops.eye(STATE_DIM, P) - K @ H
    P_post = A @ P @ ops.swap(A) + K @ meas_cov @ Kt
    P_post = 0.5 * (P_post + ops.swap(P_post))
    gain_norm = ops.gain_norm(H @ K)
    return UpdateResult(dx, P_post, innovation, nis, gain_norm)


def speed_model(v_end: Array, dv_after: Array, tau_s: Array, ops: Ops = TORCH) -> tuple[Array, Array]:
    """A speed sensor (GNSS ``|v|``, no heading needed) read at ``t_m`` inside the interval.

    v_end (B,3): nominal IMU velocity at t_k+1 in c_k axes; dv_after (B,3): the nominal velocity
    change from t_m to t_k+1 (``v_end - v(t_m)`` of the propagation); tau_s (B,): ``t_k+1 - t_m``.
    Model ``h = |v(t_m)|`` with ``v(t_m) = v_end - dv_after`` and, to first order,
    ``dv(t_m) = dv_end + tau dg`` (``v(t_m) = v_end - int (R a - g) dt``; the tilt and bias terms
    over tau << 1 s are second order). Returns ``h (B,1)`` and ``H (B,1,18)``.
    """
    v_m = v_end - dv_after
    speed = ops.sqrt(ops.clamp_min((v_m * v_m).sum(-1), 1e-24))
    u = v_m / speed[..., None]
    H = ops.zeros((v_m.shape[0], 1, STATE_DIM), v_m)
    H[:, 0, SL_V] = u
    H[:, 0, SL_G] = u * tau_s[..., None]
    return speed[..., None], H


def vertical_speed_model(
    v_end: Array, dv_after: Array, tau_s: Array, g: Array, ops: Ops = TORCH
) -> tuple[Array, Array]:
    """The vertical (up) speed of a GNSS velocity, ``h = g_hat^T v(t_m)`` with the filter's gravity
    (pointing up) as the vertical: frame-free like the speed (no heading needed).

    v_end, dv_after (B,3), tau_s (B,) as :func:`speed_model`; g (B,3) gravity in c_k axes.
    ``dh = g_hat^T (dv + tau dg)``: the direction of gravity is taken as known here (the full
    linearisation adds ``v_m^T (I - g_hat g_hat^T) dg / |g|``, which let the vertical speed's noise
    tilt the filter's gravity: lateral error 3.1 -> 7.0 mm per frame on the validation drive, docs/EKF.md).
    Returns ``h (B,1)``, ``H (B,1,18)``.
    """
    v_m = v_end - dv_after
    gn = ops.sqrt(ops.clamp_min((g * g).sum(-1), 1e-24))
    gh = g / gn[..., None]
    h = (gh * v_m).sum(-1)
    H = ops.zeros((v_m.shape[0], 1, STATE_DIM), v_m)
    H[:, 0, SL_V] = gh
    H[:, 0, SL_G] = gh * tau_s[..., None]
    return h[..., None], H


def nonholonomic_model(R_ck_bt: Array, v_end: Array, R_base_b: Array, ops: Ops = TORCH) -> tuple[Array, Array]:
    """Wheeled-vehicle pseudo-measurement: no side slip, no vertical speed at the end of the interval.

    ``v_base = R_base_b R_ck_bt^T v`` (the IMU velocity in base_link axes; lever arm neglected);
    ``h = v_base[1:3]`` (y left, z up of REP 103) measured as 0. With ``R = R_bar Exp(dphi)``:
    ``d(R^T v) = [R_bar^T v]x dphi + R_bar^T dv``. R_ck_bt (B,3,3), v_end (B,3), R_base_b (B,3,3).
    Returns ``h (B,2)`` and ``H (B,2,18)``.
    """
    Rt = ops.swap(R_ck_bt)
    v_b = (Rt @ v_end[..., None])[..., 0]
    v_base = (R_base_b @ v_b[..., None])[..., 0]
    H = ops.zeros((v_end.shape[0], 2, STATE_DIM), v_end)
    H[:, :, SL_PHI] = (R_base_b @ ops.skew(v_b))[:, 1:3]
    H[:, :, SL_V] = (R_base_b @ Rt)[:, 1:3]
    return v_base[:, 1:3], H
