"""Camera-centric relative motion (paper Eq. 4-5) against simulated ground truth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.geometry.so3 import make_transform, so3_exp, so3_log, transform_inverse
from dynadepth_core.imu import ImuError, camera_centric_motion, preintegrate
from dynadepth_core.imu.simulate import GRAVITY_W
from tests.core.imu.conftest import simulate

T0, T1 = 300_000_000, 400_000_000


def _extrinsics(phi: list[float], p_cb: list[float]) -> torch.Tensor:
    return make_transform(so3_exp(torch.tensor(phi, dtype=torch.float64)), torch.tensor(p_cb, dtype=torch.float64))


@pytest.mark.parametrize(
    "T_cb",
    [
        # KITTI-like: camera optical axes rotated from the IMU (x fwd, y left, z up) and offset ~1 m.
        _extrinsics([-1.2092, 1.2092, -1.2092], [0.3, -0.8, 1.1]),
        # A second camera 0.54 m to the side with its own extrinsics (pitfall 2: no double rotation).
        _extrinsics([-1.25, 1.18, -1.20], [-0.24, -0.75, 1.05]),
    ],
)
def test_matches_ground_truth_with_offset_imu(sinusoid, T_cb: torch.Tensor) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 200.0)
    pre = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, T1)
    s = sinusoid.state(np.array([T0, T1]) * 1e-9)
    T_wb = make_transform(torch.as_tensor(s.R_wb), torch.as_tensor(s.p_wb))  # (2, 4, 4)
    T_bc = transform_inverse(T_cb)
    T_wc = T_wb @ T_bc
    gt_T_ck_ck1 = transform_inverse(T_wc[0]) @ T_wc[1]
    R_ck_w = T_wc[0, :3, :3].T
    v_ck = R_ck_w @ torch.as_tensor(s.v_w[0])  # IMU velocity, c_k axes
    g_ck = R_ck_w @ torch.as_tensor(GRAVITY_W)  # gravity (up) in c_k axes
    T_ck_ck1 = camera_centric_motion(pre, T_cb, v_ck, g_ck)
    rot_err = so3_log(gt_T_ck_ck1[:3, :3].T @ T_ck_ck1[:3, :3]).norm()
    assert rot_err < 2e-6
    assert (T_ck_ck1[:3, 3] - gt_T_ck_ck1[:3, 3]).norm() < 2e-5
    assert gt_T_ck_ck1[:3, 3].norm() > 0.9  # ~1 m of motion: the check is not vacuous
    # Ignoring the lever arm (the R_ck_ck1 R_cb p_bc - R_cb p_bc term) is measurably wrong.
    wrong = camera_centric_motion(pre, make_transform(T_cb[:3, :3], torch.zeros(3, dtype=torch.float64)), v_ck, g_ck)
    assert (wrong[:3, 3] - gt_T_ck_ck1[:3, 3]).norm() > 1e-3


def test_batched_and_shape_errors(sinusoid) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 200.0)
    pre = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, np.array([T0, T1]), np.array([T1, T1 + 50_000_000]))
    T_cb = torch.eye(4, dtype=torch.float64)
    g_ck = torch.tensor([0.0, 0.0, 9.81], dtype=torch.float64).expand(2, 3)
    out = camera_centric_motion(pre, T_cb, torch.zeros(2, 3, dtype=torch.float64), g_ck)
    assert out.shape == (2, 4, 4) and out.dtype == torch.float64
    # Identity extrinsics, zero velocity: p = alpha - g dt^2 / 2.
    expected = pre.alpha - 0.5 * g_ck * pre.dt[:, None] ** 2
    assert torch.allclose(out[:, :3, 3], expected, atol=1e-15)
    with pytest.raises(ImuError, match="T_cb"):
        camera_centric_motion(pre, torch.eye(3), torch.zeros(2, 3), torch.zeros(2, 3))
