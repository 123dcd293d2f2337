"""EKF propagation over the IMU samples of one interval, in the camera frame c_k (paper Sec. 3.2).

Nominal state at time t in [t_k, t_k+1]: ``R_ck_bt``, ``p_ck_bt`` (the IMU body pose in c_k),
``v`` (IMU velocity in c_k axes), ``g`` (gravity in c_k axes, pointing up), biases ``b_g``, ``b_a``.
It starts at the extrinsics (``R_ck_bk = R_cb``, ``p_ck_bk = p_cb``) and is integrated with the
midpoint rule of DESIGN.md section 5, so the IMU-only end pose equals
``camera_centric_motion(preintegrate(...), T_cb, v, g)`` (paper Eq. 4-5).

Error state (right perturbation of the rotation, Eq. error_0/error_1):
``R = R_bar Exp(dphi)``, ``p = p_bar + dp``, ``v = v_bar + dv``, ``g = g_bar + dg``, ``b = b_bar + db``.
Its continuous model ``d(dx)/dt = F dx + G n`` with the paper's F and G (Sec. 3.2):

    F = [[-[w]x, 0, 0, 0, -I, 0],          G = [[-I, 0, 0, 0],
         [0, 0, I, 0, 0, 0],                    [0, 0, 0, 0],
         [-R [a]x, 0, 0, -I, 0, -R],            [0, 0, -R, 0],
         0, 0, 0]                               [0, 0, 0, 0], [0, I, 0, 0], [0, 0, 0, I]]

with ``w = w_m - b_g`` and ``a = a_m - b_a`` the bias-corrected specific force (the paper writes it
as ``R^T g + a_bar``; the same vector). Per IMU step of length dt (F at the step's midpoint):
``Phi = I + F dt + F^2 dt^2 / 2`` (Eq. for Phi), ``Q_d = Phi G Q_c G^T Phi^T dt`` and
``P <- Phi P Phi^T + Q_d = Phi (P + G Q_c G^T dt) Phi^T``. Padding steps have dt = 0: Phi = I, Q_d = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dynadepth_core.ekf.config import SL_BA, SL_BG, SL_G, SL_P, SL_PHI, SL_V, STATE_DIM
from dynadepth_core.geometry.so3 import skew, so3_exp

__all__ = ["NominalState", "propagate"]


@dataclass
class NominalState:
    """Nominal filter state at the end of an interval, all in c_k (biases in b).

    R_ck_bt (B,3,3), p_ck_bt (B,3), v_ck (B,3) velocity at the end time in c_k axes, g_ck (B,3),
    bias_gyro (B,3), bias_accel (B,3), dt_s (B,) interval length in seconds.
    """

    R_ck_bt: torch.Tensor
    p_ck_bt: torch.Tensor
    v_ck: torch.Tensor
    g_ck: torch.Tensor
    bias_gyro: torch.Tensor
    bias_accel: torch.Tensor
    dt_s: torch.Tensor


def _transition(
    omega: torch.Tensor, accel: torch.Tensor, R_mid: torch.Tensor, dt: torch.Tensor
) -> torch.Tensor:
    """``Phi = I + F dt + F^2 dt^2 / 2`` (B,18,18) for bias-corrected ``omega``, ``accel`` (B,3)."""
    batch = omega.shape[0]
    eye3 = torch.eye(3, dtype=omega.dtype, device=omega.device).expand(batch, 3, 3)
    F = omega.new_zeros(batch, STATE_DIM, STATE_DIM)
    F[:, SL_PHI, SL_PHI] = -skew(omega)
    F[:, SL_PHI, SL_BG] = -eye3
    F[:, SL_P, SL_V] = eye3
    F[:, SL_V, SL_PHI] = -R_mid @ skew(accel)
    F[:, SL_V, SL_G] = -eye3
    F[:, SL_V, SL_BA] = -R_mid
    Fdt = F * dt[:, None, None]
    eye = torch.eye(STATE_DIM, dtype=omega.dtype, device=omega.device)
    return eye + Fdt + 0.5 * (Fdt @ Fdt)


def propagate(
    gyro: torch.Tensor,
    accel: torch.Tensor,
    dt: torch.Tensor,
    R_cb: torch.Tensor,
    p_cb: torch.Tensor,
    v_ck: torch.Tensor,
    g_ck: torch.Tensor,
    bias_gyro: torch.Tensor,
    bias_accel: torch.Tensor,
    P0: torch.Tensor,
    q_diag: torch.Tensor,
) -> tuple[NominalState, torch.Tensor]:
    """Propagate the nominal state and the error covariance over one batch of intervals.

    gyro, accel (B,N,3) raw samples [rad/s, m/s^2] in b; dt (B,N-1) s (0 across padding);
    R_cb (B,3,3), p_cb (B,3) extrinsics; v_ck, g_ck, bias_gyro, bias_accel (B,3); P0 (B,18,18);
    q_diag (18,) ``diag(G Q_c G^T)``. Returns the nominal end state and ``P (B,18,18)``.
    All tensors already share dtype and device (checked by the caller).
    """
    R, p, v = R_cb, p_cb, v_ck
    P = P0
    q = torch.diag_embed(q_diag)
    a_prev = accel[:, 0] - bias_accel
    for i in range(1, gyro.shape[1]):
        step = dt[:, i - 1]
        a_next = accel[:, i] - bias_accel
        omega = 0.5 * (gyro[:, i - 1] + gyro[:, i]) - bias_gyro
        rot_vec = omega * step[:, None]
        R_next = R @ so3_exp(rot_vec)
        # F is evaluated at the step's midpoint (second-order accurate like the nominal midpoint rule).
        R_mid = R @ so3_exp(0.5 * rot_vec)
        Phi = _transition(omega, 0.5 * (a_prev + a_next), R_mid, step)
        P = Phi @ (P + q * step[:, None, None]) @ Phi.transpose(-1, -2)
        # Nominal midpoint rule (DESIGN.md section 5), in c_k: gravity enters as -g (a_m ~ R^T(a + g)).
        acc_ck = 0.5 * ((R @ a_prev[..., None]) + (R_next @ a_next[..., None])).squeeze(-1) - g_ck
        p = p + v * step[:, None] + 0.5 * acc_ck * (step * step)[:, None]
        v = v + acc_ck * step[:, None]
        R = R_next
        a_prev = a_next
    P = 0.5 * (P + P.transpose(-1, -2))
    nominal = NominalState(R, p, v, g_ck, bias_gyro, bias_accel, dt.sum(-1))
    return nominal, P
