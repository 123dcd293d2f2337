"""``synth --side-slip``: a car body yawed off its direction of travel like a real one (issue #15), with
exact kinematics and an IMU that stays consistent; off by default, and a car's option only."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.data.synthetic.drive import DriveConfig, SyntheticDrive
from dynadepth_core.data.synthetic.errors import SynthError
from dynadepth_core.data.synthetic.trajectory import SideSlipTrajectory, VehicleTrajectory
from tests.core.data.synthetic.conftest import (
    assert_derivatives_exact,
    assert_imu_reproduces_gt_relative_pose,
    small_drive,
)


def _body_velocity(st: object) -> np.ndarray:
    return np.einsum("nji,nj->ni", st.R_wb, st.v_w)  # type: ignore[attr-defined]


def test_slip_gives_a_real_cars_sideways_velocity_with_exact_kinematics() -> None:
    base = VehicleTrajectory(seed=11, duration_s=40.0, lane_y=-2.0, max_lateral_m=1.2)
    t = np.linspace(0.0, 40.0, 40001)
    st0, st = base.state(t), SideSlipTrajectory(base, seed=11).state(t)
    np.testing.assert_array_equal(st.p_wb, st0.p_wb)  # the same path, only the body turned
    np.testing.assert_array_equal(st.v_w, st0.v_w)
    vl0, vb = _body_velocity(st0)[:, 1], _body_velocity(st)
    assert np.abs(vl0).max() < 0.005  # without slip the car never slips (roll and heave give ~1 mm/s)
    speed = np.linalg.norm(vb[:, :2], axis=1)
    beta = -np.arctan2(vb[:, 1], vb[:, 0])  # the slip angle read back from the body velocity
    assert 0.2 <= abs(np.rad2deg(beta.mean())) <= 0.7 + 0.2  # the mounting yaw (+ the sinusoids' mean)
    assert 0.1 < np.rad2deg(beta.std()) < 0.4  # the slow slip: ~0.28 deg RMS
    rms = float(np.sqrt((vb[:, 1] ** 2).mean()))
    assert 0.02 < rms < 0.25, rms  # KITTI drive 0001: 0.087 m/s at 9.7 m/s
    assert speed.min() > 4.0
    assert_derivatives_exact(st, t[1] - t[0], atol_v=1e-4, atol_a=1e-3, atol_omega=1e-4)
    # drawn from its own stream: each seed its own slip, the same every time
    other = SideSlipTrajectory(base, seed=12)
    assert other.beta0 != SideSlipTrajectory(base, seed=11).beta0
    assert SideSlipTrajectory(base, seed=11).beta0 == SideSlipTrajectory(base, seed=11).beta0


@pytest.mark.parametrize("world", ["default", "randomized"])
def test_slipping_drive_keeps_the_imu_consistent(world: str) -> None:
    drive = small_drive(frames=8, seed=3, world=world, side_slip=True)
    assert isinstance(drive.trajectory, SideSlipTrajectory) or isinstance(drive.trajectory.route, SideSlipTrajectory)
    assert_imu_reproduces_gt_relative_pose(drive, max_err_m=1e-3)
    plain = small_drive(frames=8, seed=3, world=world)
    t = np.linspace(0.0, 0.7, 8)
    st, st0 = drive.trajectory.state(t), plain.trajectory.state(t)
    np.testing.assert_allclose(st.p_wb, st0.p_wb, atol=1e-12)  # the slip changes no other draw of the drive
    assert np.abs(_body_velocity(st)[:, 1]).max() > 0.01 > np.abs(_body_velocity(st0)[:, 1]).max()


def test_side_slip_is_a_cars_option() -> None:
    with pytest.raises(SynthError, match=r"--side-slip.*--motion vehicle"):
        SyntheticDrive(DriveConfig(frames=4, width=160, height=48, motion="drone", side_slip=True))
