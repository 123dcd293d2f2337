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

from dynadepth_core.ekf.config import SL_P, SL_PHI, STATE_DIM
from dynadepth_core.ekf.errors import EkfError
from dynadepth_core.ekf.ops import TORCH, Array, LinAlgFailure, Ops

__all__ = ["UpdateResult", "measurement_jacobian", "measurement_model", "update"]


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
    """Kalman update (paper Eq. ekf_update_0-1). P (B,18,18), H (B,6,18), innovation (B,6), meas_cov (B,6,6).

    ``gain_norm`` is ``||H K||_F / sqrt(6)``: the measurement-space gain ``H K = C (C + Gamma)^-1``
    (``C = H P H^T``) has eigenvalues in [0, 1), so this is about the fraction of the measurement
    the fused pose takes (0: ignored, 1: taken as is). It is detached (a diagnostic).
    """
    HP = H @ P  # (B,6,18)
    S = HP @ ops.swap(H) + meas_cov
    S = 0.5 * (S + ops.swap(S))
    # Floor for diagonal standard deviations: squares stay far above the dtype's smallest normal.
    d = ops.clamp_min(ops.sqrt(ops.clamp_min(ops.diagonal(S), 0.0)), ops.tiny(S))  # (B,6)
    eye6 = ops.eye(6, S)
    S_n = S / (d[..., :, None] * d[..., None, :]) + jitter * eye6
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
