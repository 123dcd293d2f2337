"""Undistortion to a pinhole image: straight lines come out straight (plumb_bob and equidistant)."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.geometry.undistort import (
    DistortionError,
    Undistorter,
    calibration_from_arrays,
    pinhole_K,
    scaled_to_image,
)

W, H = 752, 480
K = np.array([[458.654, 0.0, 367.215], [0.0, 457.296, 248.375], [0.0, 0.0, 1.0]])  # EuRoC cam0
RADTAN = [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0]
FISHEYE = [0.05, -0.02, 0.01, -0.003]
ROWS_N = (-0.3, 0.0, 0.25)  # horizontal lines y = const in normalised coordinates
COLS_N = (-0.45, 0.4)  # vertical lines x = const


def _distort(x: np.ndarray, y: np.ndarray, model: str, D: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """The forward camera models (normalised undistorted -> normalised distorted), written out here."""
    if model == "plumb_bob":
        k1, k2, p1, p2, k3 = D
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
    r = np.hypot(x, y)
    theta = np.arctan(r)
    k1, k2, k3, k4 = D
    theta_d = theta * (1 + k1 * theta**2 + k2 * theta**4 + k3 * theta**6 + k4 * theta**8)
    scale = np.where(r > 1e-12, theta_d / np.maximum(r, 1e-12), 1.0)
    return x * scale, y * scale


def _line_image(model: str, D: list[float]) -> np.ndarray:
    """A distorted camera's view of a grid of straight lines (3-px white lines on black), (H, W, 3) uint8."""
    img = np.zeros((H, W), np.uint8)
    t = np.linspace(-0.9, 0.9, 20000)
    pts = [(t, np.full_like(t, y0)) for y0 in ROWS_N] + [(np.full_like(t, x0), t * 0.7) for x0 in COLS_N]
    for x, y in pts:
        xd, yd = _distort(x, y, model, D)
        u = np.round(K[0, 0] * xd + K[0, 2]).astype(int)
        v = np.round(K[1, 1] * yd + K[1, 2]).astype(int)
        ok = (u >= 1) & (u < W - 1) & (v >= 1) & (v < H - 1)
        for du in (-1, 0, 1):
            for dv in (-1, 0, 1):
                img[v[ok] + dv, u[ok] + du] = 255
    return np.repeat(img[..., None], 3, axis=2)


def _row_of_line(img: np.ndarray, v_expected: float, cols: np.ndarray) -> np.ndarray:
    """Per column: the intensity-weighted row of the line near ``v_expected`` (NaN where not seen)."""
    lo, hi = int(v_expected) - 25, int(v_expected) + 26
    band = img[max(lo, 0) : hi, :, 0].astype(np.float64)
    rows = np.arange(max(lo, 0), max(lo, 0) + band.shape[0])[:, None]
    mass = band[:, cols].sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mass > 0, (band[:, cols] * rows).sum(axis=0) / mass, np.nan)


@pytest.mark.parametrize(("model", "D"), [("plumb_bob", RADTAN), ("equidistant", FISHEYE)])
def test_straight_lines_come_out_straight(model: str, D: list[float]) -> None:
    distorted = _line_image(model, D)
    calib = calibration_from_arrays(K, W, H, model, D)
    und = Undistorter()
    out, K_new = und(distorted, calib)
    assert out.shape == distorted.shape and out.dtype == np.uint8
    np.testing.assert_allclose(K_new, pinhole_K(calib))
    cols = np.arange(W)
    xn = (cols - K_new[0, 2]) / K_new[0, 0]
    near_vertical = np.min([np.abs(xn - x0) for x0 in COLS_N], axis=0) < 0.08  # crossings shift the centroid
    inner = cols[(np.abs(xn) < 0.55) & ~near_vertical]
    for y0 in ROWS_N:
        v_pinhole = K_new[1, 1] * y0 + K_new[1, 2]
        rows = _row_of_line(out, v_pinhole, inner)
        assert np.isfinite(rows).mean() > 0.95
        assert np.nanmax(np.abs(rows - v_pinhole)) < 1.0, (model, y0)  # straight and where the pinhole puts it
        if model == "plumb_bob" and y0 != 0.0:  # the input really is curved (so the test can fail)
            xd_cols = (inner - K[0, 2]) / K[0, 0]
            seen = _row_of_line(distorted, K[1, 1] * _distort(np.zeros(1), np.full(1, y0), model, D)[1][0] + K[1, 2],
                                inner[np.abs(xd_cols) < 0.5])
            assert np.nanmax(seen) - np.nanmin(seen) > 8.0
    for x0 in COLS_N:  # vertical lines: one column all the way down
        u_pinhole = K_new[0, 0] * x0 + K_new[0, 2]
        band = out[:, int(u_pinhole) - 25 : int(u_pinhole) + 26, 0].astype(np.float64)
        yn = (np.arange(H) - K_new[1, 2]) / K_new[1, 1]
        keep = (band.sum(axis=1) > 0) & (np.min([np.abs(yn - y0) for y0 in ROWS_N], axis=0) > 0.08)
        u = (band * np.arange(int(u_pinhole) - 25, int(u_pinhole) + 26)[None, :]).sum(axis=1)[keep] / band.sum(1)[keep]
        assert keep.sum() > 0.5 * H and np.abs(u - u_pinhole).max() < 1.0
    out2, _ = und(distorted, calib)
    assert und.maps_built == 1 and np.array_equal(out, out2)  # maps computed once per calibration


def test_pinhole_K_is_P_when_set_and_alpha0_otherwise() -> None:
    no_p = calibration_from_arrays(K, W, H, "plumb_bob", RADTAN)
    K0 = pinhole_K(no_p)
    assert K0[0, 0] < K[0, 0]  # alpha 0 zooms in on the valid region
    P = np.zeros((3, 4))
    P[:, :3] = [[400.0, 0, 370.0], [0, 400.0, 240.0], [0, 0, 1]]
    with_p = calibration_from_arrays(K, W, H, "plumb_bob", RADTAN, P.reshape(12))
    np.testing.assert_allclose(pinhole_K(with_p), P[:, :3])
    assert calibration_from_arrays(K, W, H, "plumb_bob", RADTAN, np.zeros(12)).P is None  # all zeros = unset


def test_no_distortion_passes_through_and_half_size_scales() -> None:
    img = np.zeros((H // 2, W // 2, 3), np.uint8)
    out, K_out = Undistorter()(img, calibration_from_arrays(K, W, H, "plumb_bob", [0.0] * 5))
    assert out is img
    np.testing.assert_allclose(K_out[0, 0], K[0, 0] / 2)
    np.testing.assert_allclose(K_out[0, 2], (K[0, 2] + 0.5) / 2 - 0.5)
    half = scaled_to_image(calibration_from_arrays(K, W, H, "plumb_bob", RADTAN), (W // 2, H // 2))
    und = Undistorter()
    out, K_half = und(img, half)
    assert out.shape == img.shape and und.maps_built == 1
    full = pinhole_K(calibration_from_arrays(K, W, H, "plumb_bob", RADTAN))
    np.testing.assert_allclose(K_half[0, 0], full[0, 0] / 2, rtol=0.02)  # alpha 0 at half size: half the focal


def test_unknown_model_and_bad_coefficients_are_clear_errors() -> None:
    img = np.zeros((H, W, 3), np.uint8)
    with pytest.raises(DistortionError, match="'fisheye62' with non-zero D is not supported"):
        Undistorter()(img, calibration_from_arrays(K, W, H, "fisheye62", [0.1, 0, 0, 0]))
    with pytest.raises(DistortionError, match="equidistant distortion needs 4"):
        Undistorter()(img, calibration_from_arrays(K, W, H, "equidistant", [0.1, 0, 0, 0, 0]))
