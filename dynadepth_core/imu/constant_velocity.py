"""The "constant velocity" ablation (issue #18, RESULTS.md): the accelerometer's motion part removed.

Per frame interval the IMU warp's translation is ``v dt`` plus the accelerometer's double integral
(paper Eq. 5). To show what the accelerometer itself contributes to the scale the depth net learns,
this ablation replaces every specific-force sample by what a sensor *at constant velocity* would
read: gravity alone, ``f_i = R_{b0 bi}^T g_b0`` (``g_b0``: the interval's gravity vector in the
first body frame, in the convention of ``imu.motion``, where a resting accelerometer reads ``g_b``;
``R_{b0 bi}``: the gyro's rotation up to sample i). The gyro and the velocity source are unchanged.
Ablation only: never used by a shipped model.
"""

from __future__ import annotations

import torch

from dynadepth_core.geometry.so3 import so3_exp
from dynadepth_core.imu.types import ImuInterval


def gravity_only_interval(interval: ImuInterval, g_b0: torch.Tensor) -> ImuInterval:
    """``interval`` (B, N) with its accel replaced by the gravity-only reading (module docstring).

    g_b0 (B, 3) [m/s^2] in the interval's first body frame. Padding stays padding (dt = 0 there).
    """
    gyro = interval.gyro
    dt = interval.dt().to(gyro.dtype)  # (B, N-1)
    R = torch.eye(3, dtype=gyro.dtype, device=gyro.device).expand(gyro.shape[0], 3, 3)
    g = g_b0.to(gyro.dtype)
    accel = []
    for i in range(gyro.shape[1]):
        accel.append((R.transpose(-1, -2) @ g[..., None])[..., 0])
        if i < dt.shape[1]:
            R = R @ so3_exp(gyro[:, i] * dt[:, i, None])
    return ImuInterval(interval.stamps_ns, gyro, torch.stack(accel, dim=1), interval.mask)
