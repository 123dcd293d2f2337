"""Camera-centric relative motion from IMU preintegration (paper Eq. 4-5, DESIGN.md §5).

With ``T_cb`` the IMU-to-camera extrinsics (``R_cb``, ``p_cb``; ``p_bc = -R_bc p_cb``):
``R_ck_ck1 = R_cb delta_R R_bc`` and
``p_ck_ck1 = R_cb alpha + R_ck_ck1 R_cb p_bc - R_cb p_bc + v_ck dt - g_ck dt^2 / 2``,
where ``v_ck`` is the IMU's velocity and ``g_ck`` gravity (pointing up) both in c_k axes.
DESIGN.md §6 pitfall 2: each camera must use its own ``T_cb`` (no double rotation of alpha).
"""

from __future__ import annotations

import torch

from dynadepth_core.geometry.so3 import make_transform
from dynadepth_core.imu.errors import ImuError
from dynadepth_core.imu.preintegration import Preintegration

__all__ = ["camera_centric_motion"]


def camera_centric_motion(
    pre: Preintegration, T_cb: torch.Tensor, v_ck: torch.Tensor, g_ck: torch.Tensor
) -> torch.Tensor:
    """``T_ck_ck1 (..., 4, 4)``: points of camera frame k+1 into camera frame k.

    Args:
        pre: preintegration over [t_k, t_k+1], batch (...).
        T_cb: (..., 4, 4) or (4, 4) IMU-to-camera transform.
        v_ck: (..., 3) IMU velocity in c_k axes [m/s].
        g_ck: (..., 3) gravity (up, |g| ~ 9.81) in c_k axes [m/s^2].
    """
    if T_cb.shape[-2:] != (4, 4) or v_ck.shape[-1:] != (3,) or g_ck.shape[-1:] != (3,):
        raise ImuError(
            f"camera_centric_motion needs T_cb (..., 4, 4), v_ck (..., 3), g_ck (..., 3); got "
            f"{tuple(T_cb.shape)}, {tuple(v_ck.shape)}, {tuple(g_ck.shape)}"
        )
    T_cb = T_cb.to(pre.alpha)
    R_cb = T_cb[..., :3, :3]
    R_bc = R_cb.transpose(-1, -2)
    p_bc = -(R_bc @ T_cb[..., :3, 3:4])[..., 0]
    R_ck_ck1 = R_cb @ pre.delta_R @ R_bc
    Rcb_pbc = (R_cb @ p_bc[..., None])[..., 0]
    dt = pre.dt[..., None]
    p_ck_ck1 = (
        (R_cb @ pre.alpha[..., None])[..., 0]
        + (R_ck_ck1 @ Rcb_pbc[..., None])[..., 0]
        - Rcb_pbc
        + v_ck.to(pre.alpha) * dt
        - 0.5 * g_ck.to(pre.alpha) * dt * dt
    )
    return make_transform(R_ck_ck1, p_ck_ck1)
