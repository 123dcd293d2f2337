"""Step-by-step reference recursion (Forster et al. 2017, Eq. 63 and 69-70) for the tests.

The library computes covariance and bias Jacobians with a closed-form transition (see
docs/MATHS.md); this plain loop over the samples, propagating ``cov <- A cov A^T + B Q B^T`` and
``J <- A J - B`` in right-perturbation coordinates, must give the same numbers.
"""

from __future__ import annotations

import torch

from dynadepth_core.geometry.so3 import right_jacobian, skew, so3_exp
from dynadepth_core.imu.types import ImuInterval, ImuNoise


def recursive_cov_and_jacobians(
    interval: ImuInterval, noise: ImuNoise, scheme: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """``cov (B, 9, 9)`` and ``J (B, 9, 6)`` (d[phi, alpha, beta] / d[b_g, b_a]) at zero bias."""
    gyro, accel = interval.gyro, interval.accel
    b, n = gyro.shape[:2]
    dts = interval.dt().to(gyro.dtype)
    eye3 = torch.eye(3, dtype=gyro.dtype).expand(b, 3, 3)
    zeros3 = torch.zeros_like(eye3)
    delta_R = eye3
    cov = torch.zeros(b, 9, 9, dtype=gyro.dtype)
    jac = torch.zeros(b, 9, 6, dtype=gyro.dtype)
    for i in range(1, n):
        dt_m = dts[:, i - 1, None, None]
        a0 = accel[:, i - 1]
        w = gyro[:, i - 1] if scheme == "euler" else 0.5 * (gyro[:, i - 1] + gyro[:, i])
        step = so3_exp(w * dts[:, i - 1, None])
        jr = right_jacobian(w * dts[:, i - 1, None])
        R_next = delta_R @ step
        if scheme == "euler":
            m_phi, m_w, m_a = -delta_R @ skew(a0), zeros3, delta_R
        else:
            r1_a1x = R_next @ skew(accel[:, i])
            m_phi = -0.5 * (delta_R @ skew(a0) + r1_a1x @ step.transpose(-1, -2))
            m_w = -0.5 * r1_a1x @ jr * dt_m
            m_a = 0.5 * (delta_R + R_next)
        A = torch.cat(
            (
                torch.cat((step.transpose(-1, -2), zeros3, zeros3), -1),
                torch.cat((0.5 * dt_m * dt_m * m_phi, eye3, dt_m * eye3), -1),
                torch.cat((dt_m * m_phi, zeros3, eye3), -1),
            ),
            -2,
        )
        b_w = torch.cat((jr, 0.5 * dt_m * m_w, m_w), -2)  # input matrices divided by dt
        b_a = torch.cat((zeros3, 0.5 * dt_m * m_a, m_a), -2)
        cov = A @ cov @ A.transpose(-1, -2) + dt_m * (
            noise.gyro_noise**2 * b_w @ b_w.transpose(-1, -2) + noise.accel_noise**2 * b_a @ b_a.transpose(-1, -2)
        )
        jac = A @ jac - dt_m * torch.cat((b_w, b_a), -1)
        delta_R = R_next
    return cov, jac
