"""Rendered images and GT depth agree with the geometry and motion: photometric warp, road depth,
determinism per seed."""

from __future__ import annotations

import numpy as np
import torch

from dynadepth_core.data.synthetic.renderer import Renderer
from dynadepth_core.data.synthetic.world import generate_scene
from tests.core.data.synthetic.conftest import camera_pose, gt_photometric_warp, small_drive


def test_warping_frame_k1_into_k_with_gt_depth_and_pose_reproduces_frame_k() -> None:
    w = gt_photometric_warp(small_drive(frames=3, width=320, height=96, seed=5), dz_bad_m=1.0)
    assert w.mask_fraction > 0.5
    assert w.l1 < 0.03
    # A wrong motion (1 m too short) is much worse: the test can fail.
    assert w.l1_bad > 2 * w.l1


def test_road_depth_matches_the_ground_plane_and_nothing_lies_below_it() -> None:
    drive = small_drive(frames=3, width=320, height=96, seed=2)
    _, times = drive.frame_times()
    T_wc = camera_pose(drive, float(times[1]))
    frame = drive.render_frame(1, 0, float(times[1]))
    K_inv = np.linalg.inv(drive.K)
    ys, xs = np.mgrid[0:96, 0:320]
    rays_c = K_inv @ np.stack((xs.ravel(), ys.ravel(), np.ones(xs.size)), 0)  # z = 1: t is the z-depth
    rays_w = T_wc[:3, :3] @ rays_c
    h = T_wc[2, 3]  # camera height above the road plane z = 0
    with np.errstate(divide="ignore"):
        ground = np.where(rays_w[2] < 0, h / -rays_w[2], np.inf).reshape(96, 320)
    depth = frame.depth.astype(np.float64)
    finite = np.isfinite(depth)
    # Nothing visible lies below the road plane.
    assert np.all(depth[finite & np.isfinite(ground)] <= ground[finite & np.isfinite(ground)] * (1 + 1e-5))
    hit_road = finite & np.isfinite(ground) & (np.abs(depth - ground) < 1e-3 * ground)
    # Where the road point lies on the open carriageway near the car, the pixel must see the road.
    p = T_wc[:3, 3:4] + rays_w * ground.reshape(1, -1)
    lane = (np.abs(p[1] - T_wc[1, 3]) < 1.0).reshape(96, 320) & (ground < 12.0)
    assert lane.sum() > 200
    assert hit_road[lane].mean() > 0.99
    assert hit_road.mean() > 0.15
    rel = np.abs(depth[hit_road] - ground[hit_road]) / ground[hit_road]
    assert rel.max() < 2e-5  # float32 exact


def test_same_seed_is_byte_identical_and_seeds_differ() -> None:
    a = small_drive(frames=3, seed=7)
    b = small_drive(frames=3, seed=7)
    c = small_drive(frames=3, seed=8)
    stamps, times = a.frame_times()
    for k in (0, 2):
        fa = a.render_frame(k, int(stamps[k]), float(times[k]))
        fb = b.render_frame(k, int(stamps[k]), float(times[k]))
        fc = c.render_frame(k, int(stamps[k]), float(times[k]))
        assert fa.rgb.tobytes() == fb.rgb.tobytes()
        assert np.array_equal(fa.depth, fb.depth, equal_nan=True)
        assert np.abs(fa.rgb.astype(int) - fc.rgb.astype(int)).mean() > 10
    assert a.scene.style.name != c.scene.style.name


def test_images_are_textured_almost_everywhere() -> None:
    drive = small_drive(frames=3, width=320, height=96, seed=1)
    fr = drive.render_frame(1, 0, 0.1)
    g = fr.rgb.astype(np.float64).mean(2)
    # Local standard deviation over 5 x 5 windows: flat regions have ~0.
    win = np.lib.stride_tricks.sliding_window_view(g, (5, 5))
    std = win.std(axis=(2, 3))
    sky = np.isnan(fr.depth)[2:-2, 2:-2]
    assert (std[~sky] > 0.5).mean() > 0.9


def test_moving_cars_move_and_static_scene_does_not() -> None:
    scene = generate_scene(4, (0.0, 100.0), moving_cars=True)
    K = np.array([[100.0, 0, 40], [0, 100.0, 12], [0, 0, 1]])
    r = Renderer(scene, K, 80, 24)
    moving = scene.boxes.vel_x != 0
    assert int(moving.sum()) >= 9  # three boxes per car
    b0 = r.primitives_at(0.0)[2].geom
    b1 = r.primitives_at(1.0)[2].geom
    dx = b1[:, 0] - b0[:, 0]
    assert torch.all(dx[~moving] == 0) and torch.all(dx[moving].abs() > 5.0)
