"""The randomized / held-out worlds: disjoint families, turns with documented yaw rates and lateral
accelerations, exact kinematics, consistent IMU, determinism per seed."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.data.synthetic.city import LAT_ACC_MAX, YAW_RATE_MAX, RouteTrajectory
from dynadepth_core.data.synthetic.errors import SynthError
from dynadepth_core.data.synthetic.randomize import heldout_settings, sample_world
from dynadepth_core.data.synthetic.sensor import jpeg_roundtrip
from tests.core.data.synthetic.conftest import (
    assert_derivatives_exact,
    assert_imu_reproduces_gt_relative_pose,
    camera_pose,
    gt_photometric_warp,
    small_drive,
)


def test_randomized_never_draws_a_heldout_setting_and_heldout_uses_all() -> None:
    for seed in range(3000):
        assert heldout_settings(sample_world(seed, "randomized")) == [], seed
    for seed in range(200):
        assert len(heldout_settings(sample_world(seed, "heldout"))) == 5, seed


def test_randomized_ranges_cover_the_documented_cameras() -> None:
    ps = [sample_world(s, "randomized") for s in range(600)]
    fx = np.array([p.camera.fx_over_w for p in ps])
    h = np.array([p.camera.height_m for p in ps])
    pitch = np.array([p.camera.pitch_deg for p in ps])
    assert fx.min() < 0.57 and fx.max() > 0.97  # KITTI 0.58 .. phones 1.0
    assert ((fx > 0.60) & (fx < 0.62)).any()  # EuRoC 0.61
    assert 1.0 <= h.min() < 1.1 and 2.1 < h.max() <= 2.2
    assert np.abs(pitch).max() <= 5.0 and np.abs(pitch).max() > 4.5
    assert any(not p.look.shadows for p in ps) and any(p.look.shadows for p in ps)  # overcast and sunny
    assert len({round(p.layout.road_half_m, 1) for p in ps}) > 20


def test_route_turns_have_documented_yaw_rates_and_lateral_accelerations() -> None:
    peaks_yaw, peaks_lat, n_turns = [], [], 0
    for seed in range(6):
        tr = RouteTrajectory(seed, 25.0, lane_y=-2.0)
        t = np.linspace(0.0, 25.0, 5001)
        st = tr.state(t)
        body_a = np.einsum("nji,nj->ni", st.R_wb, st.a_w)
        yaw = np.abs(st.omega_b[:, 2])
        lat = np.abs(body_a[:, 1])
        assert yaw.max() <= YAW_RATE_MAX + 0.02  # body z rate includes a little roll/pitch coupling
        assert lat.max() <= LAT_ACC_MAX + 0.1
        speed = np.linalg.norm(st.v_w, axis=1)
        assert speed.min() > 3.0 and speed.max() < 14.0
        n_turns += len(tr.turns)
        if tr.turns:
            peaks_yaw.append(yaw.max())
            peaks_lat.append(lat.max())
            # A turn is a real 90-degree change of heading.
            heading = np.arctan2(st.v_w[:, 1], st.v_w[:, 0])
            assert np.abs(np.unwrap(heading)[-1] - heading[0]) > np.pi / 2 - 0.05 or len(tr.turns) > 1
    assert n_turns >= 6  # >= one turn per 25 s drive on average
    assert max(peaks_yaw) > 0.3 and max(peaks_lat) > 1.5
    # The same in a generated drive's (noise-free) IMU: gyro z is the body yaw rate.
    drive = small_drive(frames=200, seed=0, world="randomized", width=16, height=8)
    imu = drive.imu()
    assert 0.25 < np.abs(imu.gyro[:, 2]).max() <= YAW_RATE_MAX + 0.02
    st = drive.trajectory.state((imu.stamps_ns - imu.stamps_ns[0]) * 1e-9 - 0.2)
    lat = np.abs(np.einsum("nji,nj->ni", st.R_wb, st.a_w)[:, 1])
    assert 1.0 < lat.max() <= LAT_ACC_MAX + 0.1


def test_route_derivatives_are_exact() -> None:
    tr = RouteTrajectory(4, 20.0, lane_y=-1.5)
    t = np.linspace(0.0, 20.0, 20001)
    assert_derivatives_exact(tr.state(t), t[1] - t[0], atol_v=1e-5, atol_a=2e-4, atol_omega=2e-5)


@pytest.mark.parametrize("world", ["randomized", "heldout"])
def test_preintegrated_imu_reproduces_gt_relative_pose(world: str) -> None:
    assert_imu_reproduces_gt_relative_pose(small_drive(frames=8, seed=2, world=world), max_err_m=1e-3)


def test_same_seed_is_identical_families_and_seeds_differ() -> None:
    a = small_drive(frames=3, seed=7, world="randomized")
    b = small_drive(frames=3, seed=7, world="randomized")
    c = small_drive(frames=3, seed=8, world="randomized")
    h = small_drive(frames=3, seed=7, world="heldout")
    fa, fb, fc, fh = (next(iter(d.frames())) for d in (a, b, c, h))
    assert np.array_equal(fa.rgb, fb.rgb) and np.array_equal(fa.depth, fb.depth, equal_nan=True)
    assert np.array_equal(a.K, b.K) and np.array_equal(a.T_bc, b.T_bc)
    assert not np.array_equal(fa.rgb, fc.rgb) and not np.array_equal(a.K, c.K)
    assert not np.array_equal(fa.rgb, fh.rgb)
    # The camera sits at the drawn height above the road.
    assert camera_pose(a, 0.0)[2, 3] == pytest.approx(a.world_params.camera.height_m, abs=0.05)


def test_randomized_frames_have_depth_objects_and_shadows() -> None:
    drive = small_drive(frames=3, seed=2, world="randomized", width=192, height=64)
    assert drive.world_params.look.shadows
    fr = next(iter(drive.frames()))
    valid = np.isfinite(fr.depth)
    assert valid.mean() > 0.4 and fr.rgb.std() > 10
    # Turning shadows off brightens some pixels (cast shadows exist), and only where the sun is blocked.
    rgb_sh, _ = drive.renderer.render(fr.T_wb @ drive.T_bc, fr.t_s)
    drive.renderer._occluders = {}
    drive.renderer.shader.shadow_fn = None
    rgb_lit, _ = drive.renderer.render(fr.T_wb @ drive.T_bc, fr.t_s)
    diff = (rgb_lit - rgb_sh).sum(-1)
    assert (diff > 0.02).mean() > 0.01 and diff.min() > -1e-5


def test_jpeg_roundtrip_is_close_but_lossy() -> None:
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(128, 40, (37, 53, 3)), 0, 255).astype(np.uint8)
    img[:, :20] = 90
    out = jpeg_roundtrip(img, 50)
    assert out.shape == img.shape and out.dtype == np.uint8
    err = np.abs(out.astype(float) - img.astype(float))
    assert 0.5 < err.mean() < 40 and err[:, :12].mean() < 3  # flat areas survive


def test_bad_world_and_motion_are_refused() -> None:
    with pytest.raises(SynthError, match="--world"):
        small_drive(world="moon")
    with pytest.raises(SynthError, match="--motion"):
        small_drive(motion="teleport")


@pytest.mark.parametrize(("world", "motion", "seed"), [("randomized", "vehicle", 2), ("randomized", "handheld", 3)])
def test_photometric_warp_holds_with_shadows_and_the_camera_model(world: str, motion: str, seed: int) -> None:
    """Warping frame k+1 into k with GT depth and pose reproduces frame k (static shadows,
    view-independent shading; what is left is the camera noise, JPEG and vignetting)."""
    drive = small_drive(frames=3, width=320, height=96, seed=seed, world=world, motion=motion)
    w = gt_photometric_warp(drive, dz_bad_m=0.5)
    assert w.mask_fraction > 0.3
    assert w.l1 < 0.04 and w.l1_bad > 1.5 * w.l1, (w.l1, w.l1_bad)


@pytest.mark.parametrize("motion", ["vehicle", "drone"])
def test_fx_over_w_changes_only_the_focal_length(motion: str) -> None:
    """``synth --fx-over-w``: the same drive seen by another lens (the imu-mode scale follows the focal
    length, docs/RESULTS.md 2026-12-23): K changes, the motion and the world's other draws do not, and a
    narrower view shows the centre of the wider one magnified."""
    a = small_drive(frames=3, seed=5, world="randomized", motion=motion)
    b = small_drive(frames=3, seed=5, world="randomized", motion=motion, fx_over_w=0.9)
    assert b.K[0, 0] == pytest.approx(0.9 * 160) and b.K[1, 1] == b.K[0, 0]
    assert a.K[0, 0] != b.K[0, 0] and a.K[0, 2] == b.K[0, 2] and a.K[1, 2] == b.K[1, 2]
    assert np.array_equal(camera_pose(a, 0.2), camera_pose(b, 0.2)) and np.array_equal(a.T_bc, b.T_bc)
    fa, fb = (next(iter(d.frames())) for d in (a, b))
    # one ray below the principal point (the road) lands fb/fa times farther from it in b, same depth
    c, r = a.K[0, 2], a.K[1, 2]
    ra, rb = r + 8.0, r + 8.0 * b.K[0, 0] / a.K[0, 0]
    da, db = fa.depth[round(ra), round(c)], fb.depth[round(rb), round(c)]
    assert np.isfinite(da) and db == pytest.approx(da, rel=0.08)


def test_fx_over_w_is_refused_where_the_rig_sets_the_intrinsics() -> None:
    with pytest.raises(SynthError, match="--fx-over-w applies to --world randomized/heldout"):
        small_drive(fx_over_w=0.7)
    with pytest.raises(SynthError, match=r"0\.2\.\.3\.0 image widths"):
        small_drive(world="randomized", fx_over_w=5.0)
