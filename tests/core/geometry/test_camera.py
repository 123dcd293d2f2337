"""Pinhole camera: intrinsics scaling/resizing, backprojection and projection."""

from __future__ import annotations

import pytest
import torch

from dynadepth_core.geometry import GeometryError, backproject, project, resize_intrinsics, scale_intrinsics

f64 = torch.float64
K = torch.tensor([[100.0, 0.0, 31.5], [0.0, 90.0, 23.5], [0.0, 0.0, 1.0]], dtype=f64)


def test_scale_and_resize_intrinsics() -> None:
    half = scale_intrinsics(K, 0.5, 0.25)
    assert half.tolist() == [[50.0, 0.0, 15.75], [0.0, 22.5, 5.875], [0.0, 0.0, 1.0]]
    # Pixel-centre convention: a principal point at the exact image centre stays at the centre.
    small = resize_intrinsics(K, (48, 64), (24, 32))
    assert small[0, 2].item() == pytest.approx(15.5) and small[1, 2].item() == pytest.approx(11.5)
    assert small[0, 0].item() == pytest.approx(50.0) and small[1, 1].item() == pytest.approx(45.0)
    plain = resize_intrinsics(K, (48, 64), (24, 32), half_pixel=False)
    assert plain[0, 2].item() == pytest.approx(15.75)
    batched = resize_intrinsics(K.expand(3, 3, 3), (48, 64), (96, 128))
    assert batched.shape == (3, 3, 3) and batched[2, 0, 2].item() == pytest.approx(63.5)
    with pytest.raises(GeometryError, match="positive"):
        scale_intrinsics(K, 0.0, 1.0)
    with pytest.raises(GeometryError, match=r"K must have shape \(\.\.\., 3, 3\)"):
        scale_intrinsics(K[:2], 1.0, 1.0)


def test_backproject_project_round_trip() -> None:
    b, h, w = 2, 6, 8
    depth = torch.rand(b, 1, h, w, dtype=f64) * 10 + 1
    Ks = K.expand(b, 3, 3)
    pts = backproject(depth, Ks)
    assert pts.shape == (b, 3, h, w)
    assert torch.equal(pts[:, 2:3], depth)
    # Hand value: pixel (row 2, col 5) at depth z -> x = (5 - cx) z / fx.
    z = depth[0, 0, 2, 5]
    assert pts[0, 0, 2, 5].item() == pytest.approx(((5 - 31.5) * z / 100.0).item())
    assert pts[0, 1, 2, 5].item() == pytest.approx(((2 - 23.5) * z / 90.0).item())
    pix, zz = project(pts, Ks)
    assert pix.shape == (b, h, w, 2) and torch.equal(zz, depth)
    v, u = torch.meshgrid(torch.arange(h, dtype=f64), torch.arange(w, dtype=f64), indexing="ij")
    assert torch.allclose(pix[..., 0], u.expand(b, h, w), atol=1e-12)
    assert torch.allclose(pix[..., 1], v.expand(b, h, w), atol=1e-12)


def test_project_is_finite_at_zero_depth_and_checks_shapes() -> None:
    pts = torch.zeros(1, 3, 2, 2, dtype=f64)
    pix, _ = project(pts, K[None])
    assert torch.isfinite(pix).all()
    with pytest.raises(GeometryError, match="backproject needs depth"):
        backproject(torch.ones(1, 2, 3, 3), K[None])
    with pytest.raises(GeometryError, match="project needs points"):
        project(torch.ones(2, 3, 3, 3), K[None])
