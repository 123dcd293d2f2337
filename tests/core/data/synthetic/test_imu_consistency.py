"""The noise-free IMU integrated between frames reproduces the ground-truth relative camera pose."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.data.synthetic.trajectory import VehicleTrajectory
from dynadepth_core.imu.motion import camera_centric_motion
from dynadepth_core.imu.preintegration import preintegrate
from tests.core.data.synthetic.conftest import (
    assert_derivatives_exact,
    camera_pose,
    small_drive,
)


def _rot_err_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


@pytest.mark.parametrize("imu_rate", [100.0, 400.0])
def test_preintegrated_imu_reproduces_gt_relative_pose(imu_rate: float) -> None:
    drive = small_drive(frames=12, imu_rate_hz=imu_rate, seed=3)
    imu = drive.imu()
    stamps, times = drive.frame_times()
    T_cb = torch.from_numpy(drive.cfg.rig.T_cb())
    g_w = np.array([0.0, 0.0, GRAVITY_M_S2])
    worst_p, worst_r = 0.0, 0.0
    for k in range(len(stamps) - 1):
        pre = preintegrate(
            imu.stamps_ns, torch.from_numpy(imu.gyro), torch.from_numpy(imu.accel), int(stamps[k]), int(stamps[k + 1])
        )
        st = drive.trajectory.state(np.array([times[k]]))
        R_cw = drive.cfg.rig.T_cb()[:3, :3] @ st.R_wb[0].T
        v_ck = torch.from_numpy(R_cw @ st.v_w[0])
        g_ck = torch.from_numpy(R_cw @ g_w)
        T_ck_ck1 = camera_centric_motion(pre, T_cb, v_ck, g_ck).numpy()
        T_gt = np.linalg.inv(camera_pose(drive, times[k])) @ camera_pose(drive, times[k + 1])
        worst_p = max(worst_p, float(np.linalg.norm(T_ck_ck1[:3, 3] - T_gt[:3, 3])))
        worst_r = max(worst_r, _rot_err_deg(T_ck_ck1[:3, :3].T @ T_gt[:3, :3]))
        assert np.linalg.norm(T_gt[:3, 3]) > 0.4  # the car really moves (>= 5 m/s at 10 Hz)
    assert worst_p < 1e-3  # < 1 mm
    assert worst_r < 0.01  # < 0.01 deg


def test_trajectory_is_kitti_like_and_derivatives_are_exact() -> None:
    tr = VehicleTrajectory(seed=11, duration_s=40.0, lane_y=-2.0, max_lateral_m=1.2)
    t = np.linspace(0.0, 40.0, 40001)
    st = tr.state(t)
    speed = np.linalg.norm(st.v_w, axis=1)
    assert 5.0 <= speed.min() and speed.max() <= 15.0
    assert np.abs(st.omega_b[:, 2]).max() <= 0.3 + 1e-6
    assert np.abs(st.omega_b[:, 2]).max() > 0.05  # it does turn
    accel_fwd = np.einsum("nji,nj->ni", st.R_wb, st.a_w)[:, 0]
    assert accel_fwd.min() < -0.3 and accel_fwd.max() > 0.3  # accelerates and brakes
    assert np.abs(st.p_wb[:, 1] + 2.0).max() <= 1.2 + 1e-9
    # Central differences of position/velocity/attitude match the analytic derivatives.
    assert_derivatives_exact(st, t[1] - t[0], atol_v=1e-5, atol_a=1e-4, atol_omega=1e-5)
    # Camera ~1.65 m above the road.
    drive = small_drive(frames=3)
    assert camera_pose(drive, 0.0)[2, 3] == pytest.approx(1.65, abs=0.05)
