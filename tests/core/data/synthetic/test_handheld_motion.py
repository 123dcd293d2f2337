"""`synth --motion handheld`: EuRoC-like 6-DoF excitation in the documented ranges, exact
kinematics and an IMU consistent with the rendered poses, in every world."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.imu.motion import camera_centric_motion
from dynadepth_core.imu.preintegration import preintegrate
from tests.core.data.synthetic.conftest import camera_pose, small_drive


def test_handheld_excitation_is_in_the_documented_ranges() -> None:
    for seed in range(8):
        world = ("default", "randomized", "heldout")[seed % 3]
        drive = small_drive(frames=150, seed=seed, world=world, motion="handheld", width=16, height=8)
        t = np.linspace(0.0, 14.9, 3000)
        st = drive.trajectory.state(t)
        peak = np.abs(st.omega_b).max(0)
        assert (peak > 0.35).all() and (peak[:2] <= 1.05).all() and peak[2] <= 1.55, (seed, peak)
        acc = np.linalg.norm(st.a_w, axis=1)
        assert 2.0 < acc.max() < 8.0, (seed, acc.max())
        speed = np.linalg.norm(st.v_w[:, :2], axis=1).mean()
        assert 0.9 < speed < 1.6, (seed, speed)
        cam_z = np.stack([camera_pose(drive, float(x))[2, 3] for x in t[::100]])
        assert cam_z.max() - cam_z.min() > 0.1  # the camera height varies


def test_handheld_derivatives_are_exact() -> None:
    drive = small_drive(frames=100, seed=5, world="randomized", motion="handheld")
    t = np.linspace(0.0, 9.9, 9901)
    st = drive.trajectory.state(t)
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(st.p_wb, dt, axis=0)[1:-1], st.v_w[1:-1], atol=5e-5)
    np.testing.assert_allclose(np.gradient(st.v_w, dt, axis=0)[1:-1], st.a_w[1:-1], atol=1e-3)
    dR = np.gradient(st.R_wb, dt, axis=0)
    W = np.einsum("nji,njk->nik", st.R_wb, dR)
    omega_fd = np.stack((W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]), 1)
    np.testing.assert_allclose(omega_fd[1:-1], st.omega_b[1:-1], atol=5e-4)


@pytest.mark.parametrize("world", ["default", "randomized"])
def test_handheld_imu_reproduces_gt_relative_pose(world: str) -> None:
    drive = small_drive(frames=6, seed=1, world=world, motion="handheld", imu_rate_hz=400.0)
    imu = drive.imu()
    stamps, times = drive.frame_times()
    T_cb = torch.from_numpy(drive.cfg.rig.T_cb())
    g_w = np.array([0.0, 0.0, GRAVITY_M_S2])
    for k in range(len(stamps) - 1):
        pre = preintegrate(
            imu.stamps_ns, torch.from_numpy(imu.gyro), torch.from_numpy(imu.accel), int(stamps[k]), int(stamps[k + 1])
        )
        st = drive.trajectory.state(np.array([times[k]]))
        R_cw = drive.cfg.rig.T_cb()[:3, :3] @ st.R_wb[0].T
        T = camera_centric_motion(pre, T_cb, torch.from_numpy(R_cw @ st.v_w[0]), torch.from_numpy(R_cw @ g_w)).numpy()
        T_gt = np.linalg.inv(camera_pose(drive, times[k])) @ camera_pose(drive, times[k + 1])
        assert np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < 2e-3
    fr = next(iter(drive.frames()))
    assert np.isfinite(fr.depth).mean() > 0.3 and fr.rgb.std() > 5
