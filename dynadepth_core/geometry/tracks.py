"""A camera's translation between two frames from sparse tracks, predicted depth and a known rotation.

Used by the estimator's visual measurement (``visual_translation: tracks``, the default, issue #15) and
by the ``imu`` velocity source's alignment (``method.align_translation: tracks``, issue #18): the
pose net's translation along the track is nearly the drive's average step (ninth session: a slope of
0.11-0.60 against the true forward step), an offset the IMU cannot see. Geometry has no such prior:
points tracked from one frame to the next (pyramidal Lucas-Kanade with a forward-backward check), lifted
to 3-D with the depth net's depth in the frame that has it, rotated by the gyro's rotation, leave only
the translation to be found, a three-parameter least-squares problem on the reprojection error (PnP
with a known rotation; cf. Kneip et al., "Robust real-time visual odometry with a single camera and an
IMU", BMVC 2011, who take the rotation from the gyro for the same reason: fewer unknowns, fewer
degenerate cases).

The result has the depth's scale, whatever it is; the alignment solves one scale per window, so a
depth net that is 20 % too far gives metric velocities all the same. What matters is that the
translation's *shape* over a window (its changes along the track) is geometric.

Conventions: ``R``, ``t`` map the depth frame's points into the other frame, ``x_o = R x_d + t``
(``geometry`` module's ``T_ab``: ``x_a = T_ab x_b``). Points are pixels (u, v) of the given ``K``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dynadepth_core.geometry.errors import GeometryError

TRANSLATION_SOURCES = ("pose_net", "tracks")
"""Where a relative pose's translation comes from: the pose net's, or :func:`pair_translation`."""


@dataclass(frozen=True)
class TrackOptions:
    """Feature tracking and the robust translation solve.

    max_points: corners detected in the depth frame; quality / min_distance: ``goodFeaturesToTrack``'s; window /
    levels: Lucas-Kanade's window [px] and pyramid levels above the image (7 px: with the true depth and rotation
    a 15 px window made rendered car drives' steps 1.7-2.6 % short, a 7 px one within -0.8..+0.4 %; twelfth
    session, docs/ESTIMATOR.md; 2 levels, not 3: under the evaluation's moving-object squares 3 levels left
    15-30 of ~100 pairs without an estimate, the coarsest level's window covering a square for most points,
    2 levels about one, clean pairs as accurate; sixteenth session, docs/RESULTS.md); fb_max_px: largest
    forward-backward disagreement kept [px]; cauchy_px: the Cauchy loss's
    scale on the reprojection error [px]; min_inliers: fewer points with a residual under 3 ``cauchy_px`` give no
    estimate; depth_rel_sigma: the relative 1-sigma of one frame's depth level, added as ``sigma^2 t t^T`` (the
    shipped depth net's steps err ~3 % RMS from frame to frame on the validation drives; the residuals cannot see
    it, since a scaled depth fits a scaled translation exactly); cross_rel_sigma / cross_y_rel_sigma: relative
    1-sigmas across the direction of travel u = t/|t|, added as ``(sigma |t|)^2 s s^T`` along s = the unit vector
    across u in the camera's x-z plane (sideways, for a forward camera) and along u x s (toward the camera's y axis:
    up/down): the error the residual RMS cannot see because it is common to all points (the gyro's rotation error,
    depth errors that vary with the scene's layout); sideways and vertical errors differ 3x on car drives, hence
    two; 0 = off. normalise: track on :func:`normalised_gray` images (default) instead of plain
    :func:`to_gray_u8` ones (False only to measure what the standardisation does). grid: corners detected per
    cell of (rows, columns), each cell with its share of ``max_points`` and its own quality threshold
    (:func:`detect_corners`), so that a few high-contrast corners (the evaluation's moving-object squares, a
    lamp) cannot raise the threshold for the whole image; (2, 2) chosen on the 640x192 validation drives
    (sixteenth session, docs/RESULTS.md: camera + IMU RPE mean 2.03 -> 1.98 % clean, 5.85 -> 5.40 % under
    moving objects; 4 x 2, 6 x 2 and 8 x 3 within 0.1 of it); (1, 1) = one detection over the whole image.
    """

    max_points: int = 300
    quality: float = 0.005
    min_distance: int = 4
    window: int = 7
    levels: int = 2
    fb_max_px: float = 0.5
    cauchy_px: float = 1.0
    min_inliers: int = 20
    depth_rel_sigma: float = 0.1
    cross_rel_sigma: float = 0.0
    cross_y_rel_sigma: float = 0.0
    iterations: int = 10
    normalise: bool = True
    grid: tuple[int, int] = (2, 2)


@dataclass(frozen=True)
class TranslationEstimate:
    """t (3,) and its covariance (3, 3) in the convention of the module docstring; ``inliers`` the
    points within 3 Cauchy scales; ``rms_px`` their reprojection RMS."""

    t: np.ndarray
    cov: np.ndarray
    inliers: int
    rms_px: float


def to_gray_u8(img: np.ndarray) -> np.ndarray:
    """(3, H, W) or (H, W, 3) RGB, float in [0, 1] or uint8 -> (H, W) uint8 grey."""
    a = np.asarray(img)
    if a.ndim != 3 or 3 not in (a.shape[0], a.shape[-1]):
        raise GeometryError(f"image of shape {a.shape}: expected (3, H, W) or (H, W, 3) RGB")
    if a.shape[0] == 3 and a.shape[-1] != 3:
        a = np.moveaxis(a, 0, -1)
    if a.dtype != np.uint8:
        a = np.clip(a * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY)


NORMALISED_MEAN, NORMALISED_STD = 128.0, 45.0
"""Grey level and spread :func:`normalised_gray` maps every frame to before tracking."""


def normalised_gray(img: np.ndarray) -> np.ndarray:
    """:func:`to_gray_u8` standardised to mean 128 and standard deviation 45 (clipped to 0-255).

    Lucas-Kanade assumes a pixel keeps its brightness from frame to frame; an exposure or gain change
    (auto-exposure, the evaluation's ``--degrade illumination``: brightness and contrast factors of
    0.5-1.5 per frame) breaks that for every pixel at once. Standardising each frame undoes any such
    affine change before tracking (twelfth session, validation drive under ``illumination``: 23 of 59
    pairs without an estimate before, none after; ``benchmarks/tracks_bias.py``). A flat image stays
    flat."""
    g = to_gray_u8(img).astype(np.float32)
    std = float(g.std())
    if std < 1e-3:
        return np.full(g.shape, int(NORMALISED_MEAN), dtype=np.uint8)
    out = (g - float(g.mean())) * (NORMALISED_STD / std) + NORMALISED_MEAN
    return np.clip(out + 0.5, 0.0, 255.0).astype(np.uint8)


def tracking_gray(img: np.ndarray, opts: TrackOptions = TrackOptions()) -> np.ndarray:
    """The grey image :func:`track` is given: :func:`normalised_gray`, or :func:`to_gray_u8` without
    ``opts.normalise``."""
    return normalised_gray(img) if opts.normalise else to_gray_u8(img)


def detect_corners(gray: np.ndarray, opts: TrackOptions = TrackOptions()) -> np.ndarray | None:
    """Shi-Tomasi corners of ``gray`` ((N, 1, 2) float32 or None): over the whole image, or per cell of
    ``opts.grid`` (rows, columns), each cell with its share of ``max_points`` and its own quality threshold."""
    rows, cols = opts.grid
    if rows * cols <= 1:
        return cv2.goodFeaturesToTrack(gray, opts.max_points, opts.quality, opts.min_distance, blockSize=5)
    h, w = gray.shape
    per_cell = max(1, -(-opts.max_points // (rows * cols)))
    found = []
    for r in range(rows):
        y0, y1 = r * h // rows, (r + 1) * h // rows
        for c in range(cols):
            x0, x1 = c * w // cols, (c + 1) * w // cols
            cell = np.ascontiguousarray(gray[y0:y1, x0:x1])
            pts = cv2.goodFeaturesToTrack(cell, per_cell, opts.quality, opts.min_distance, blockSize=5)
            if pts is not None and len(pts):
                found.append(pts.reshape(-1, 2) + np.array([x0, y0], dtype=np.float32))
    return np.concatenate(found).reshape(-1, 1, 2).astype(np.float32) if found else None


def track(gray_d: np.ndarray, gray_o: np.ndarray, opts: TrackOptions = TrackOptions()) -> tuple[np.ndarray, np.ndarray]:
    """Corners of ``gray_d`` tracked into ``gray_o``: (N, 2) pixels in each, forward-backward checked."""
    corners = detect_corners(gray_d, opts)
    if corners is None or len(corners) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    p_d = corners.astype(np.float32).reshape(-1, 1, 2)
    win = (opts.window, opts.window)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    p_o, st, _ = cv2.calcOpticalFlowPyrLK(gray_d, gray_o, p_d, np.empty(0), winSize=win, maxLevel=opts.levels,
                                          criteria=crit)
    back, st_b, _ = cv2.calcOpticalFlowPyrLK(gray_o, gray_d, p_o, np.empty(0), winSize=win, maxLevel=opts.levels,
                                             criteria=crit)
    fb = np.linalg.norm((np.asarray(back) - p_d).reshape(-1, 2), axis=1)
    ok = (np.asarray(st).ravel() == 1) & (np.asarray(st_b).ravel() == 1) & (fb < opts.fb_max_px)
    p_o = np.asarray(p_o)
    h, w = gray_o.shape
    q = p_o.reshape(-1, 2)
    ok &= (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    return p_d.reshape(-1, 2)[ok].astype(np.float64), q[ok].astype(np.float64)


def solve_translation(
    X: np.ndarray, uv_o: np.ndarray, K: np.ndarray, R: np.ndarray, t0: np.ndarray | None = None,
    opts: TrackOptions = TrackOptions(),
) -> TranslationEstimate | None:
    """t minimising the Cauchy-robust reprojection error of ``R X + t`` at ``uv_o`` (pixels of ``K``).

    X (N, 3): points in the depth frame; t0: a start (e.g. the pose net's; zero if None). Gauss-Newton
    with iteratively reweighted residuals; covariance ``sigma^2 (J^T W J)^-1`` with sigma the weighted
    residual RMS, plus the depth level's ``depth_rel_sigma^2 t t^T`` (and the ``cross_rel_sigma`` /
    ``cross_y_rel_sigma`` terms, :func:`cross_covariance`). None when fewer than ``min_inliers`` points
    remain in front of the camera and within 3 Cauchy scales, or the result is not finite."""
    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    uv = np.asarray(uv_o, dtype=np.float64).reshape(-1, 2)
    if len(X) != len(uv):
        raise GeometryError(f"{len(X)} points but {len(uv)} observations")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    m = np.c_[(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy]  # normalised observations
    a = X @ np.asarray(R, dtype=np.float64).T
    t = np.zeros(3) if t0 is None else np.asarray(t0, dtype=np.float64).copy()
    c = opts.cauchy_px / fx  # the loss scale in normalised units
    H = np.eye(3)
    w = r2 = np.zeros(len(X))
    front = np.zeros(len(X), dtype=bool)
    for _ in range(opts.iterations):
        y = a + t
        front = y[:, 2] > 1e-3
        if front.sum() < opts.min_inliers:
            return None
        z = np.where(front, y[:, 2], 1.0)
        pr = y[:, :2] / z[:, None]
        r = (m - pr) * front[:, None]
        r2 = (r**2).sum(1)
        w = front / (1.0 + r2 / c**2)
        # d(pr)/dt per point: J = [[1/z, 0, -x/z], [0, 1/z, -y/z]]; H = sum w J^T J, g = sum w J^T r written
        # out (einsum over (N, 2, 3) arrays was a third of the estimator's tracks time)
        wz = w / z
        wz2 = wz / z
        px, py = pr[:, 0], pr[:, 1]
        s0, sx, sy = wz2.sum(), (wz2 * px).sum(), (wz2 * py).sum()
        H = np.array([[s0, 0.0, -sx], [0.0, s0, -sy], [-sx, -sy, (wz2 * (px * px + py * py)).sum()]])
        g = np.array([(wz * r[:, 0]).sum(), (wz * r[:, 1]).sum(), -(wz * (px * r[:, 0] + py * r[:, 1])).sum()])
        try:
            dt = np.linalg.solve(H + 1e-12 * np.eye(3), g)
        except np.linalg.LinAlgError:
            return None
        t = t + dt
        if np.linalg.norm(dt) < 1e-7 * (1.0 + np.linalg.norm(t)):
            break
    inl = front & (r2 < (3 * c) ** 2)
    if inl.sum() < opts.min_inliers:
        return None
    sigma2 = float((w * r2).sum() / max(2.0 * w.sum() - 3.0, 1.0))
    try:
        cov = sigma2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return None
    cov = cov + opts.depth_rel_sigma**2 * np.outer(t, t)
    cov = cov + cross_covariance(t, opts.cross_rel_sigma, opts.cross_y_rel_sigma)
    if not (np.isfinite(t).all() and np.isfinite(cov).all()):
        return None
    return TranslationEstimate(t=t, cov=0.5 * (cov + cov.T), inliers=int(inl.sum()),
                               rms_px=float(np.sqrt(r2[inl].mean()) * fx))


def step_axes(t: np.ndarray) -> np.ndarray:
    """(3, 3) rows u = t/|t| (along the step), s (the unit vector across it in the camera's x-z plane) and
    w = u x s (up/down across it): the axes the tracks' relative sigmas are stated on. A t along the camera's
    y axis has no x-z direction across it: s is then the camera's x axis. A zero t raises ValueError."""
    t = np.asarray(t, dtype=np.float64)
    n = float(np.linalg.norm(t))
    if n == 0.0:
        raise ValueError("a zero step has no direction")
    ux, uy, uz = t / n
    h = float(np.hypot(ux, uz))  # e_y x u = (uz, 0, -ux): its length is that of u's x-z part
    s = np.array([uz / h, 0.0, -ux / h]) if h > 1e-9 else np.array([1.0, 0.0, 0.0])
    w = np.array([uy * s[2] - uz * s[1], uz * s[0] - ux * s[2], ux * s[1] - uy * s[0]])  # u x s
    return np.stack([t / n, s, w])


def cross_covariance(t: np.ndarray, rel_x: float, rel_y: float) -> np.ndarray:
    """(3, 3) ``(rel_x |t|)^2 s s^T + (rel_y |t|)^2 w w^T`` with s, w the across-axes of :func:`step_axes`;
    zero for a zero t or zero sigmas."""
    t = np.asarray(t, dtype=np.float64)
    n = float(np.linalg.norm(t))
    if n == 0.0 or (rel_x <= 0.0 and rel_y <= 0.0):
        return np.zeros((3, 3))
    _, s, w = step_axes(t)
    return (rel_x * n) ** 2 * np.outer(s, s) + (rel_y * n) ** 2 * np.outer(w, w)


def with_translation_cov(cov6: np.ndarray, cov_t: np.ndarray) -> np.ndarray:
    """A ``[rot, trans]`` (6, 6) covariance whose translation block is ``cov_t`` (3, 3), e.g. the tracks',
    and whose rotation-translation cross terms are dropped (the two come from different sensors)."""
    out = np.zeros((6, 6))
    out[:3, :3] = np.asarray(cov6, dtype=np.float64)[:3, :3]
    out[3:, 3:] = cov_t
    return out


def lift(uv: np.ndarray, depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) with the (H, W) depth map at their nearest pixel -> (M, 3) points in the camera and
    the mask (N,) of pixels with a finite positive depth."""
    h, w = depth.shape
    iu = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)
    iv = np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
    d = depth[iv, iu].astype(np.float64)
    ok = np.isfinite(d) & (d > 0)
    x = (uv[ok, 0] - K[0, 2]) / K[0, 0]
    y = (uv[ok, 1] - K[1, 2]) / K[1, 1]
    return np.c_[x, y, np.ones_like(x)] * d[ok, None], ok


def pair_translation(
    img_a: np.ndarray, img_b: np.ndarray, depth: np.ndarray, K: np.ndarray, R_ab: np.ndarray,
    depth_in: str, t0_ab: np.ndarray | None = None, opts: TrackOptions = TrackOptions(),
) -> TranslationEstimate | None:
    """``t_ab`` of ``x_a = R_ab x_b + t_ab`` from frames a, b (RGB; each standardised by
    :func:`normalised_gray` before tracking), the depth (H, W) of frame
    ``depth_in`` ('a' or 'b'), intrinsics ``K`` of those images and the rotation ``R_ab`` (the gyro's).
    ``t0_ab``: a start (the pose net's). None when too few points track. The same as
    :func:`track` on the two :func:`tracking_gray` images (depth frame first) followed by
    :func:`translation_from_tracks`; the estimator runs the two halves apart (the tracking beside the
    depth net)."""
    _check_depth_in(depth_in)
    ga, gb = tracking_gray(img_a, opts), tracking_gray(img_b, opts)
    uv_d, uv_o = track(gb, ga, opts) if depth_in == "b" else track(ga, gb, opts)
    return translation_from_tracks(uv_d, uv_o, depth, K, R_ab, depth_in, t0_ab, opts)


def _check_depth_in(depth_in: str) -> None:
    if depth_in not in ("a", "b"):
        raise GeometryError(f"depth_in {depth_in!r}: use 'a' or 'b'")


def translation_from_tracks(
    uv_d: np.ndarray, uv_o: np.ndarray, depth: np.ndarray, K: np.ndarray, R_ab: np.ndarray,
    depth_in: str, t0_ab: np.ndarray | None = None, opts: TrackOptions = TrackOptions(),
) -> TranslationEstimate | None:
    """:func:`pair_translation` from tracks already made: ``uv_d`` (N, 2) pixels of the depth frame
    ``depth_in`` and ``uv_o`` (N, 2) the same points in the other frame (:func:`track`'s output)."""
    _check_depth_in(depth_in)
    R_ab = np.asarray(R_ab, dtype=np.float64)
    X, ok = lift(uv_d, depth, K)
    if depth_in == "b":  # x_a = R_ab x_b + t_ab directly
        return solve_translation(X, uv_o[ok], K, R_ab, t0_ab, opts)
    # depth in a: x_b = R_ba x_a + t_ba with R_ba = R_ab^T, t_ba = -R_ab^T t_ab
    R_ba = R_ab.T
    t0 = None if t0_ab is None else -R_ba @ np.asarray(t0_ab, dtype=np.float64)
    est = solve_translation(X, uv_o[ok], K, R_ba, t0, opts)
    if est is None:
        return None
    return TranslationEstimate(t=-R_ab @ est.t, cov=R_ab @ est.cov @ R_ab.T, inliers=est.inliers, rms_px=est.rms_px)
