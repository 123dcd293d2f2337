"""`synth --motion handheld` and `--motion drone`: 6-DoF excitation in the documented ranges, exact
kinematics and an IMU consistent with the rendered poses, in every world."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from tests.core.data.synthetic.conftest import (
    assert_derivatives_exact,
    assert_imu_reproduces_gt_relative_pose,
    camera_pose,
    small_drive,
)

# bob, sway and surge amplitudes [m] and the height change's frequency [rad/s] of seed 3 (randomized world),
# as drawn by the handheld motion before the drone profile existed
HANDHELD_SEED3 = [0.030698364649689593, 0.03491491534779273, 0.01079500311752725, 0.5701971718248703]
T_15S = np.linspace(0.0, 14.9, 3000)


def _drive_and_states(seed: int, motion: str) -> tuple[Any, Any]:
    """A 15 s drive of ``motion`` in the world that seed picks (default / randomized / heldout) and its
    exact states on :data:`T_15S`."""
    world = ("default", "randomized", "heldout")[seed % 3]
    drive = small_drive(frames=150, seed=seed, world=world, motion=motion, width=16, height=8)
    return drive, drive.trajectory.state(T_15S)


def _excursions(drive: Any) -> Any:
    """The :class:`HandheldTrajectory` (the randomized worlds wrap it in a ``GradedTrajectory``)."""
    traj = drive.trajectory
    return traj.route if hasattr(traj, "route") else traj


def test_handheld_excitation_is_in_the_documented_ranges() -> None:
    for seed in range(8):
        drive, st = _drive_and_states(seed, "handheld")
        t = T_15S
        peak = np.abs(st.omega_b).max(0)
        assert (peak > 0.35).all() and (peak[:2] <= 1.05).all() and peak[2] <= 1.55, (seed, peak)
        acc = np.linalg.norm(st.a_w, axis=1)
        assert 2.0 < acc.max() < 8.0, (seed, acc.max())
        speed = np.linalg.norm(st.v_w[:, :2], axis=1).mean()
        assert 0.9 < speed < 1.6, (seed, speed)
        cam_z = np.stack([camera_pose(drive, float(x))[2, 3] for x in t[::100]])
        assert cam_z.max() - cam_z.min() > 0.1  # the camera height varies


def test_drone_weaves_tens_of_centimetres_across_and_up_with_bounded_rates() -> None:
    for seed in range(6):
        drive, st = _drive_and_states(seed, "drone")
        t = T_15S
        base: Any = _excursions(drive)
        assert base.profile.name == "drone"
        lateral = base.sway.d(t, 0)
        assert 0.35 < np.abs(lateral).max() <= 1.0, (seed, np.abs(lateral).max())
        vertical = base.bob.d(t, 0) + base.height_var.d(t, 0)
        assert 0.15 < np.ptp(vertical) / 2 <= 1.0, (seed, np.ptp(vertical))
        assert np.abs(st.omega_b).max() <= 1.2, (seed, np.abs(st.omega_b).max(0))
        acc = np.linalg.norm(st.a_w, axis=1)
        assert 0.5 < acc.max() < 6.0, (seed, acc.max())
        cam_z = np.stack([camera_pose(drive, float(x))[2, 3] for x in t[::100]])
        assert cam_z.min() > 0.9 and cam_z.max() < 4.0, (seed, cam_z.min(), cam_z.max())


def test_the_handheld_profile_draws_what_it_drew_before_the_drone_profile() -> None:
    # same drives per seed: the numbers of the first handheld implementation (seed 3, randomized world)
    drive = small_drive(frames=20, seed=3, world="randomized", motion="handheld", width=16, height=8)
    base: Any = _excursions(drive)
    assert base.profile.name == "handheld"
    np.testing.assert_allclose(
        [base.bob.amp[0], base.sway.amp[0], base.surge.amp[0], base.height_var.freq[0]], HANDHELD_SEED3, rtol=1e-12
    )


@pytest.mark.parametrize("motion", ["handheld", "drone"])
def test_handheld_derivatives_are_exact(motion: str) -> None:
    drive = small_drive(frames=100, seed=5, world="randomized", motion=motion)
    t = np.linspace(0.0, 9.9, 9901)
    assert_derivatives_exact(drive.trajectory.state(t), t[1] - t[0], atol_v=5e-5, atol_a=1e-3, atol_omega=5e-4)


@pytest.mark.parametrize(
    ("world", "motion"), [("default", "handheld"), ("randomized", "handheld"), ("randomized", "drone")]
)
def test_handheld_imu_reproduces_gt_relative_pose(world: str, motion: str) -> None:
    drive = small_drive(frames=6, seed=1, world=world, motion=motion, imu_rate_hz=400.0)
    assert_imu_reproduces_gt_relative_pose(drive, max_err_m=2e-3)
    fr = next(iter(drive.frames()))
    assert np.isfinite(fr.depth).mean() > 0.3 and fr.rgb.std() > 5
