"""The "constant velocity" ablation's IMU (issue #18): gravity-only specific force that the motion model
integrates to exactly ``v dt`` -- the accelerometer's motion part removed, nothing else."""

from __future__ import annotations

import math

import torch

from dynadepth_core.geometry.so3 import make_transform, so3_exp
from dynadepth_core.imu.constant_velocity import gravity_only_interval
from dynadepth_core.imu.motion import camera_centric_motion
from dynadepth_core.imu.preintegration import preintegrate_interval
from dynadepth_core.imu.types import ImuInterval


def _interval(gyro: torch.Tensor, n: int = 21, rate_hz: float = 200.0) -> ImuInterval:
    b = gyro.shape[0]
    stamps = (torch.arange(n, dtype=torch.int64) * int(1e9 / rate_hz)).expand(b, n).clone()
    accel = torch.randn(b, n, 3, dtype=torch.float64)  # anything: the ablation replaces it
    return ImuInterval(stamps, gyro[:, None, :].expand(b, n, 3).clone(), accel, torch.ones(b, n, dtype=torch.bool))


def test_without_rotation_every_sample_reads_gravity() -> None:
    g_b0 = torch.tensor([[0.1, -0.2, 9.8], [9.8, 0.0, 0.3]], dtype=torch.float64)
    out = gravity_only_interval(_interval(torch.zeros(2, 3, dtype=torch.float64)), g_b0)
    assert torch.allclose(out.accel, g_b0[:, None, :].expand_as(out.accel), atol=1e-12)


def test_gravity_only_samples_integrate_to_v_dt_while_turning() -> None:
    """Through the real preintegration and Eq. 4-5, the translation is v dt (the camera mount included)."""
    gyro = torch.tensor([[0.0, 0.0, 0.8], [0.3, -0.5, 0.2]], dtype=torch.float64)  # rad/s, a swerve
    interval = _interval(gyro)
    R_cb = so3_exp(torch.tensor([[-math.pi / 2, 0.0, 0.0]], dtype=torch.float64))[0]
    T_cb = make_transform(R_cb, torch.tensor([0.1, -0.05, 0.2], dtype=torch.float64)).expand(2, 4, 4)
    g_c = torch.tensor([[0.0, -9.80665, 0.0], [0.5, -9.7, 0.4]], dtype=torch.float64)
    v_c = torch.tensor([[0.0, 0.0, 9.0], [1.0, 0.2, 7.0]], dtype=torch.float64)
    g_b = (R_cb.T @ g_c[..., None])[..., 0]
    pre = preintegrate_interval(gravity_only_interval(interval, g_b))
    T = camera_centric_motion(pre, T_cb, v_c, g_c)
    # rotation as measured, translation v dt plus the lever arm's rotation (the camera is not at the IMU)
    p_bc = -(R_cb.T @ T_cb[0, :3, 3])
    R_ck_ck1 = R_cb @ pre.delta_R @ R_cb.T
    expect = v_c * pre.dt[:, None] + (R_ck_ck1 @ (R_cb @ p_bc)) - R_cb @ p_bc
    assert torch.allclose(T[:, :3, 3], expect, atol=2e-6), (T[:, :3, 3], expect)
    real = camera_centric_motion(preintegrate_interval(interval), T_cb, v_c, g_c)[:, :3, 3]
    assert float((real - expect).norm(dim=1).min()) > 1e-3  # random accel: the ablation changed something
