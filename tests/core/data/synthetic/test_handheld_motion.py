"""`synth --motion handheld`: EuRoC-like 6-DoF excitation in the documented ranges, exact
kinematics and an IMU consistent with the rendered poses, in every world."""

from __future__ import annotations

import numpy as np
import pytest

from tests.core.data.synthetic.conftest import (
    assert_derivatives_exact,
    assert_imu_reproduces_gt_relative_pose,
    camera_pose,
    small_drive,
)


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
    assert_derivatives_exact(drive.trajectory.state(t), t[1] - t[0], atol_v=5e-5, atol_a=1e-3, atol_omega=5e-4)


@pytest.mark.parametrize("world", ["default", "randomized"])
def test_handheld_imu_reproduces_gt_relative_pose(world: str) -> None:
    drive = small_drive(frames=6, seed=1, world=world, motion="handheld", imu_rate_hz=400.0)
    assert_imu_reproduces_gt_relative_pose(drive, max_err_m=2e-3)
    fr = next(iter(drive.frames()))
    assert np.isfinite(fr.depth).mean() > 0.3 and fr.rgb.std() > 5
