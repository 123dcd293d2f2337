"""geometry.tracks: the translation of a known rotation from tracked points and depth (issue #18)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dynadepth_core.geometry.errors import GeometryError
from dynadepth_core.geometry.so3_np import so3_exp
from dynadepth_core.geometry.tracks import (
    NORMALISED_STD,
    TrackOptions,
    cross_covariance,
    normalised_gray,
    pair_translation,
    solve_translation,
    to_gray_u8,
)

K = np.array([[240.0, 0.0, 160.0], [0.0, 240.0, 48.0], [0.0, 0.0, 1.0]])
W, H = 320, 96


def _project(Y: np.ndarray) -> np.ndarray:
    return (Y[:, :2] / Y[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


def _points(rng: np.random.Generator, n: int) -> np.ndarray:
    uv = rng.uniform([0, 0], [W, H], (n, 2))
    z = rng.uniform(3.0, 30.0, n)
    return np.c_[(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(n)] * z[:, None]


def test_solve_translation_is_exact_without_noise_and_robust_to_outliers() -> None:
    rng = np.random.default_rng(0)
    X = _points(rng, 200)
    R = so3_exp(np.array([0.01, -0.02, 0.005]))
    t = np.array([0.03, -0.01, 0.25])
    uv = _project(X @ R.T + t)
    est = solve_translation(X, uv, K, R)
    assert est is not None
    np.testing.assert_allclose(est.t, t, atol=1e-6)
    # 0.3 px of tracking noise and 20 % of the points 5-30 px off (moving objects, bad tracks)
    uv_n = uv + rng.normal(0.0, 0.3, uv.shape)
    bad = rng.random(len(uv)) < 0.2
    uv_n[bad] += rng.uniform(5.0, 30.0, (bad.sum(), 2)) * rng.choice([-1, 1], (bad.sum(), 2))
    est = solve_translation(X, uv_n, K, R, t0=np.zeros(3))
    assert est is not None and est.inliers >= 0.7 * len(X)
    assert np.linalg.norm(est.t - t) < 0.1 * np.linalg.norm(t)
    # its 1-sigma is not absurd: the error is within 4 sigma per axis
    assert np.all(np.abs(est.t - t) < 4.0 * np.sqrt(np.diag(est.cov)))
    # a depth twice as far gives a translation twice as long (the alignment's window scale absorbs it)
    est2 = solve_translation(2.0 * X, uv, K, R)
    assert est2 is not None
    np.testing.assert_allclose(est2.t, 2.0 * t, atol=1e-6)


def test_cross_sigmas_widen_the_covariance_across_the_direction_of_travel_only() -> None:
    rng = np.random.default_rng(2)
    X = _points(rng, 200)
    R = so3_exp(np.array([0.0, 0.01, 0.0]))
    t = np.array([0.05, -0.02, 1.0])
    uv = _project(X @ R.T + t) + rng.normal(0.0, 0.3, (200, 2))
    base = solve_translation(X, uv, K, R, opts=TrackOptions(depth_rel_sigma=0.05))
    wide = solve_translation(X, uv, K, R, opts=TrackOptions(depth_rel_sigma=0.05, cross_rel_sigma=0.03,
                                                            cross_y_rel_sigma=0.007))
    assert base is not None and wide is not None
    np.testing.assert_allclose(wide.t, base.t)
    n = np.linalg.norm(wide.t)
    u = wide.t / n
    added = wide.cov - base.cov
    assert abs(u @ added @ u) < 1e-12  # nothing along the travel
    side = np.cross([0.0, 1.0, 0.0], u)  # sideways: across the travel in the camera's x-z plane
    side /= np.linalg.norm(side)
    updown = np.cross(u, side)
    np.testing.assert_allclose(side @ added @ side, (0.03 * n) ** 2, rtol=1e-9)
    np.testing.assert_allclose(updown @ added @ updown, (0.007 * n) ** 2, rtol=1e-9)
    assert abs(side @ added @ updown) < 1e-12
    assert np.all(cross_covariance(np.zeros(3), 0.03, 0.007) == 0.0)
    # a motion straight along the camera's y axis still gets both terms, across it
    up = cross_covariance(np.array([0.0, 2.0, 0.0]), 0.03, 0.007)
    np.testing.assert_allclose(np.diag(up), [(0.06) ** 2, 0.0, (0.014) ** 2], atol=1e-15)


def test_solve_translation_gives_none_for_too_few_points() -> None:
    rng = np.random.default_rng(1)
    X = _points(rng, 10)
    assert solve_translation(X, _project(X), K, np.eye(3), opts=TrackOptions(min_inliers=20)) is None
    with pytest.raises(GeometryError, match="observations"):
        solve_translation(X, _project(X)[:5], K, np.eye(3))


def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 1.5)
    img = (img - img.min()) / (img.max() - img.min())
    return np.repeat(img[None], 3, axis=0)  # (3, H, W) in [0, 1]


@pytest.mark.parametrize("depth_in", ["a", "b"])
def test_pair_translation_recovers_the_motion_over_a_textured_plane(depth_in: str) -> None:
    """A fronto-parallel plane 6 m away in the depth frame; the other frame rendered by the plane's
    homography for a known rotation and translation (sideways and forward)."""
    Z = 6.0
    R_ab = so3_exp(np.array([0.0, 0.01, 0.0]))
    t_ab = np.array([0.12, 0.0, 0.3])
    # the motion from the depth frame d into the other frame o: x_o = R x_d + t
    R, t = (R_ab, t_ab) if depth_in == "b" else (R_ab.T, -R_ab.T @ t_ab)
    n = np.array([0.0, 0.0, 1.0])
    Hmat = K @ (R + np.outer(t, n) / Z) @ np.linalg.inv(K)  # pixels of d -> pixels of o
    img_d = _texture(3)
    img_o = np.stack([cv2.warpPerspective(c.astype(np.float32), Hmat, (W, H), flags=cv2.INTER_LINEAR) for c in img_d])
    imgs = {"a": img_o, "b": img_d} if depth_in == "b" else {"a": img_d, "b": img_o}
    depth = np.full((H, W), Z)
    est = pair_translation(imgs["a"], imgs["b"], depth, K, R_ab, depth_in, t0_ab=np.zeros(3))
    assert est is not None and est.inliers >= 50
    np.testing.assert_allclose(est.t, t_ab, atol=0.03)
    # the forward component is geometric, not a prior: a start 3x too long along z does not stick
    est2 = pair_translation(imgs["a"], imgs["b"], depth, K, R_ab, depth_in, t0_ab=np.array([0.0, 0.0, 0.9]))
    assert est2 is not None and abs(est2.t[2] - t_ab[2]) < 0.03


def test_an_exposure_change_between_the_frames_does_not_change_the_translation() -> None:
    """The evaluation's ``--degrade illumination`` (brightness and contrast factors in 0.5-1.5 per frame,
    like an auto-exposure step): each frame's grey image is standardised before tracking, so the
    tracks and the translation are those of the unchanged pair."""
    Z = 8.0
    t_ab = np.array([0.05, 0.0, 0.6])  # forward motion over a textured plane
    Hmat = K @ (np.eye(3) + np.outer(t_ab, [0.0, 0.0, 1.0]) / Z) @ np.linalg.inv(K)
    img_b = _texture(5)
    img_a = np.stack([cv2.warpPerspective(c.astype(np.float32), Hmat, (W, H), flags=cv2.INTER_LINEAR) for c in img_b])
    depth = np.full((H, W), Z)
    clean = pair_translation(img_a, img_b, depth, K, np.eye(3), "b", np.zeros(3))
    mean = img_a.mean()
    dark = np.clip(((img_a * 0.55) - mean * 0.55) * 0.6 + mean * 0.55, 0.0, 1.0)  # brightness -45 %, contrast -40 %
    changed = pair_translation(dark, img_b, depth, K, np.eye(3), "b", np.zeros(3))
    assert clean is not None and changed is not None
    np.testing.assert_allclose(clean.t, t_ab, atol=0.01)
    np.testing.assert_allclose(changed.t, clean.t, atol=0.005)
    assert changed.inliers >= 0.8 * clean.inliers
    g = normalised_gray(dark)
    assert abs(float(g.mean()) - 128.0) < 1.0 and abs(float(g.std()) - NORMALISED_STD) < 1.0
    assert (normalised_gray(np.full((3, H, W), 0.3)) == 128).all()  # flat stays flat, no division by 0


def test_featureless_images_give_no_estimate_and_bad_shapes_are_refused() -> None:
    flat = np.full((3, H, W), 0.5)
    assert pair_translation(flat, flat, np.full((H, W), 5.0), K, np.eye(3), "b") is None
    with pytest.raises(GeometryError, match="depth_in"):
        pair_translation(flat, flat, np.full((H, W), 5.0), K, np.eye(3), "c")
    with pytest.raises(GeometryError, match="RGB"):
        to_gray_u8(np.zeros((H, W)))


def test_corners_per_cell_are_not_starved_by_a_few_high_contrast_ones() -> None:
    """A faint texture with one black square on white (the evaluation's moving-object squares): one detection
    over the image keeps almost only the square's strong corners (the quality threshold is relative to the
    strongest); per 2 x 2 cell every cell gets its share and the translation is still found."""
    from dynadepth_core.geometry.tracks import detect_corners

    faint = (0.5 + 0.02 * (_texture(7) - 0.5)).mean(0)  # a low-contrast scene
    img = faint.copy()
    img[4:44, 15:65] = 1.0  # a black square on a white frame, inside the top-left cell: strong corners
    img[9:39, 20:60] = 0.0
    gray = to_gray_u8(np.stack([img] * 3))
    whole = detect_corners(gray, TrackOptions(grid=(1, 1)))
    cells = detect_corners(gray, TrackOptions(grid=(2, 2)))
    assert whole is not None and cells is not None

    def per_cell(pts: np.ndarray) -> list[int]:
        p = pts.reshape(-1, 2)
        return [int(((p[:, 0] >= c * W / 2) & (p[:, 0] < (c + 1) * W / 2) & (p[:, 1] >= r * H / 2)
                     & (p[:, 1] < (r + 1) * H / 2)).sum()) for r in range(2) for c in range(2)]

    assert max(per_cell(whole)[1:]) < 5  # the square took (almost) all of them: the other cells are empty
    assert min(per_cell(cells)[1:]) >= 20  # per cell, every other cell has corners of the scene
    assert len(cells) <= TrackOptions().max_points + 4
