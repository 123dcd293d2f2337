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

import torch

from dynadepth_core.ekf.config import SL_P, SL_PHI, STATE_DIM
from dynadepth_core.ekf.errors import EkfError
from dynadepth_core.geometry.so3 import right_jacobian_inv, skew, so3_log

__all__ = ["UpdateResult", "measurement_jacobian", "measurement_model", "update"]


def measurement_model(
    R_ck_bt: torch.Tensor, p_ck_bt: torch.Tensor, R_bc: torch.Tensor, p_bc: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``h(x)``: relative camera pose from the IMU pose in c_k.

    R_ck_bt (B,3,3), p_ck_bt (B,3), R_bc (B,3,3), p_bc (B,3) -> (phi (B,3), p_ck_ck1 (B,3)).
    """
    phi = so3_log(R_ck_bt @ R_bc)
    p = (R_ck_bt @ p_bc[..., None]).squeeze(-1) + p_ck_bt
    return phi, p


def measurement_jacobian(
    phi: torch.Tensor, R_ck_bt: torch.Tensor, R_cb: torch.Tensor, p_bc: torch.Tensor
) -> torch.Tensor:
    """``H = d h / d dx`` (B,6,18) at rotation vector ``phi`` (B,3) of ``R_ck_ck1``."""
    batch = phi.shape[0]
    H = phi.new_zeros(batch, 6, STATE_DIM)
    H[:, 0:3, SL_PHI] = right_jacobian_inv(phi) @ R_cb
    H[:, 3:6, SL_PHI] = -R_ck_bt @ skew(p_bc)
    H[:, 3:6, SL_P] = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return H


@dataclass
class UpdateResult:
    """dx (B,18) correction, P (B,18,18) posterior, innovation (B,6), nis (B,), gain_norm (B,)."""

    dx: torch.Tensor
    P: torch.Tensor
    innovation: torch.Tensor
    nis: torch.Tensor
    gain_norm: torch.Tensor


def _tiny(dtype: torch.dtype) -> float:
    """Floor for diagonal standard deviations: squares stay far above the dtype's smallest normal."""
    return 1e-150 if dtype == torch.float64 else 1e-18


def update(
    P: torch.Tensor, H: torch.Tensor, innovation: torch.Tensor, meas_cov: torch.Tensor, jitter: float
) -> UpdateResult:
    """Kalman update (paper Eq. ekf_update_0-1). P (B,18,18), H (B,6,18), innovation (B,6), meas_cov (B,6,6).

    ``gain_norm`` is ``||H K||_F / sqrt(6)``: the measurement-space gain ``H K = C (C + Gamma)^-1``
    (``C = H P H^T``) has eigenvalues in [0, 1), so this is about the fraction of the measurement
    the fused pose takes (0: ignored, 1: taken as is). It is detached (a diagnostic).
    """
    HP = H @ P  # (B,6,18)
    S = HP @ H.transpose(-1, -2) + meas_cov
    S = 0.5 * (S + S.transpose(-1, -2))
    d = torch.diagonal(S, dim1=-2, dim2=-1).clamp_min(0.0).sqrt().clamp_min(_tiny(S.dtype))  # (B,6)
    eye6 = torch.eye(6, dtype=S.dtype, device=S.device)
    S_n = S / (d[..., :, None] * d[..., None, :]) + jitter * eye6
    L, info = torch.linalg.cholesky_ex(S_n)
    if bool((info > 0).any()):
        # Indefinite (e.g. a non-PSD Gamma): retry the failing items with a jitter that dominates.
        bad = (info > 0)[:, None, None]
        S_n = torch.where(bad, S_n + 1e-3 * eye6, S_n)
        try:
            L = torch.linalg.cholesky(S_n)
        except torch.linalg.LinAlgError as err:
            raise EkfError(
                "innovation covariance H P H^T + meas_cov is not positive definite: pass a symmetric "
                "positive (semi-)definite meas_cov (B,6,6), e.g. diag(exp(log_var)) from the pose net"
            ) from err
    # K^T = S^-1 H P = D^-1 S_n^-1 D^-1 H P.
    Kt = torch.cholesky_solve(HP / d[..., :, None], L) / d[..., :, None]  # (B,6,18)
    K = Kt.transpose(-1, -2)
    dx = (K @ innovation[..., None]).squeeze(-1)
    white = torch.linalg.solve_triangular(L, (innovation / d)[..., None], upper=False).squeeze(-1)
    nis = (white * white).sum(-1)
    eye = torch.eye(STATE_DIM, dtype=P.dtype, device=P.device)
    A = eye - K @ H
    P_post = A @ P @ A.transpose(-1, -2) + K @ meas_cov @ Kt
    P_post = 0.5 * (P_post + P_post.transpose(-1, -2))
    with torch.no_grad():
        gain_norm = torch.linalg.matrix_norm(H @ K) / 6**0.5
    return UpdateResult(dx, P_post, innovation, nis, gain_norm)
