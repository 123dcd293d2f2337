"""The differentiable inverse warp (issue #3 items 4, 5): exactness on a textured plane, mask, gradcheck."""

from __future__ import annotations

import math

import pytest
import torch

from dynadepth_core.geometry import (
    GeometryError,
    backproject,
    inverse_warp,
    make_transform,
    so3_exp,
    transform_inverse,
)

f64 = torch.float64
H, W = 24, 32
K = torch.tensor([[30.0, 0.0, 15.5], [0.0, 30.0, 11.5], [0.0, 0.0, 1.0]], dtype=f64)


def _texture(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """A smooth 2-channel pattern on the plane's (x, y) coordinates [m]."""
    return torch.stack((torch.sin(1.3 * x) * torch.cos(0.9 * y), torch.cos(0.7 * x + 0.4 * y)), 1)


def _render_plane(T_w_cam: torch.Tensor, plane_z: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Image and depth of the plane z_w = plane_z seen by a camera with pose ``T_w_cam`` (1,4,4)."""
    ray = backproject(torch.ones(1, 1, H, W, dtype=f64), K[None]).reshape(1, 3, -1)
    R, p = T_w_cam[:, :3, :3], T_w_cam[:, :3, 3:4]
    ray_w = R @ ray
    lam = (plane_z - p[:, 2:3]) / ray_w[:, 2:3]  # depth along the optical axis (ray z = 1)
    pts_w = p + lam * ray_w
    img = _texture(pts_w[:, 0], pts_w[:, 1]).reshape(1, 2, H, W)
    return img, lam.reshape(1, 1, H, W)


def test_identity_and_one_pixel_shift() -> None:
    src = torch.rand(2, 3, H, W, dtype=f64)
    depth = torch.full((2, 1, H, W), 4.0, dtype=f64)
    eye = torch.eye(4, dtype=f64).expand(2, 4, 4)
    warped, valid = inverse_warp(src, depth, eye, K.expand(2, 3, 3))
    assert torch.allclose(warped, src, atol=1e-13) and valid.min() == 1.0
    shift = eye.clone()
    shift[:, 0, 3] = 4.0 / 30.0  # moves every point one pixel right in the source view
    warped, valid = inverse_warp(src, depth, shift, K.expand(2, 3, 3), padding_mode="zeros")
    assert torch.allclose(warped[..., :-1], src[..., 1:], atol=1e-12)
    assert valid[..., :-1].min() == 1.0 and valid[..., -1].max() == 0.0
    assert warped[..., -1].abs().max() < 1e-12  # zeros padding outside the source image


def test_reconstructs_a_textured_plane() -> None:
    T_w_tgt = make_transform(so3_exp(torch.tensor([[0.02, -0.03, 0.01]], dtype=f64)), torch.zeros(1, 3, dtype=f64))
    T_w_src = make_transform(
        so3_exp(torch.tensor([[-0.01, 0.04, -0.02]], dtype=f64)), torch.tensor([[0.15, -0.05, 0.3]], dtype=f64)
    )
    tgt, depth_tgt = _render_plane(T_w_tgt, 6.0)
    src, _ = _render_plane(T_w_src, 6.0)
    T_src_tgt = transform_inverse(T_w_src) @ T_w_tgt
    warped, valid = inverse_warp(src, depth_tgt, T_src_tgt, K[None])
    err = (warped - tgt).abs()[valid.expand_as(warped) > 0]
    assert valid.mean() > 0.7
    # Only bilinear interpolation error remains (texture amplitude 1; worst at the half-pixel margin).
    assert err.max() < 0.04 and err.mean() < 3e-3
    # A wrong scale (half the translation) is clearly worse: the warp is metric.
    wrong = T_src_tgt.clone()
    wrong[:, :3, 3] *= 0.5
    warped_wrong, valid_w = inverse_warp(src, depth_tgt, wrong, K[None])
    assert (warped_wrong - tgt).abs()[valid_w.expand_as(warped) > 0].mean() > 5 * err.mean()


def test_validity_mask_depth_and_behind_camera() -> None:
    src = torch.rand(1, 1, H, W, dtype=f64)
    depth = torch.full((1, 1, H, W), 5.0, dtype=f64)
    depth[0, 0, 0, 0] = 0.0
    depth[0, 0, 0, 1] = -1.0
    depth[0, 0, 0, 2] = math.nan
    warped, valid = inverse_warp(src, depth, torch.eye(4, dtype=f64)[None], K[None])
    assert valid[0, 0, 0, :3].tolist() == [0.0, 0.0, 0.0] and valid[0, 0, 0, 3] == 1.0
    assert torch.isfinite(warped).all()
    # Source camera 10 m ahead: every point lies behind it.
    ahead = torch.eye(4, dtype=f64)[None].clone()
    ahead[0, 2, 3] = -10.0
    warped, valid = inverse_warp(src, depth, ahead, K[None], padding_mode="zeros")
    assert valid.max() == 0.0 and warped.abs().max() == 0.0


def test_gradcheck_warp() -> None:
    g = torch.Generator().manual_seed(0)
    src = torch.rand(1, 2, 5, 6, generator=g, dtype=f64, requires_grad=True)
    depth = (2 + torch.rand(1, 1, 5, 6, generator=g, dtype=f64)).requires_grad_()
    phi = torch.tensor([[0.01, -0.02, 0.015]], dtype=f64, requires_grad=True)
    trans = torch.tensor([[0.05, 0.02, -0.03]], dtype=f64, requires_grad=True)
    Ks = torch.tensor([[[5.0, 0.0, 2.5], [0.0, 5.0, 2.0], [0.0, 0.0, 1.0]]], dtype=f64)

    def fn(src_: torch.Tensor, depth_: torch.Tensor, phi_: torch.Tensor, trans_: torch.Tensor) -> torch.Tensor:
        return inverse_warp(src_, depth_, make_transform(so3_exp(phi_), trans_), Ks)[0]

    assert torch.autograd.gradcheck(fn, (src, depth, phi, trans))


def test_float32_and_shape_errors() -> None:
    src = torch.rand(1, 3, H, W)
    warped, valid = inverse_warp(src, torch.ones(1, 1, H, W), torch.eye(4)[None], K[None].float())
    assert warped.dtype == torch.float32 and valid.dtype == torch.float32
    assert torch.allclose(warped, src, atol=1e-5)
    with pytest.raises(GeometryError, match="padding_mode"):
        inverse_warp(src, torch.ones(1, 1, H, W), torch.eye(4)[None], K[None], padding_mode="reflect")
    with pytest.raises(GeometryError, match=r"T_src_tgt \(1, 3, 4\)"):
        inverse_warp(src, torch.ones(1, 1, H, W), torch.eye(4)[None, :3], K[None])


def test_rotate_view_turns_one_view_into_another_of_the_same_centre() -> None:
    """rotate_view(img_b, K, R_ab^T) is what camera a (same centre, other orientation) sees: the pose
    net's gyro-derotated input (ModelConfig.pose_derotate)."""
    from dynadepth_core.geometry.warp import rotate_view

    p = torch.tensor([0.2, -0.1, 0.0], dtype=f64)
    R_a = so3_exp(torch.tensor([[0.02, -0.01, 0.03]], dtype=f64))
    R_b = so3_exp(torch.tensor([[-0.03, 0.06, -0.02]], dtype=f64))  # ~3.9 deg apart
    img_a, _ = _render_plane(make_transform(R_a, p[None]), 6.0)
    img_b, _ = _render_plane(make_transform(R_b, p[None]), 6.0)
    R_ab = R_a.transpose(-1, -2) @ R_b  # X_a = R_ab X_b
    out = rotate_view(img_b, K[None], R_ab.transpose(-1, -2))
    inner = (slice(None), slice(None), slice(4, H - 4), slice(4, W - 4))
    err = (out - img_a)[inner].abs().max()
    assert err < 0.02, err  # bilinear sampling of a smooth texture
    assert (img_b - img_a)[inner].abs().max() > 10 * err  # the turn itself is large
    # identity rotation is the identity; float32/bf16 inputs keep their dtype
    torch.testing.assert_close(rotate_view(img_b, K[None], torch.eye(3, dtype=f64)[None]), img_b)
    assert rotate_view(img_b.to(torch.bfloat16), K[None], R_ab).dtype == torch.bfloat16
    with pytest.raises(GeometryError, match="rotate_view needs"):
        rotate_view(img_b, K, R_ab)


def test_the_compiled_warp_matches_the_eager_one_with_its_gradients() -> None:
    """``inverse_warp(compiled=True)`` (training with ``run.compile_losses``): the geometry fused by
    ``torch.compile``, the same warped images, masks and gradients to float32 rounding, also where depths are
    invalid."""
    import functools

    compiled_inverse_warp = functools.partial(inverse_warp, compiled=True)
    g = torch.Generator().manual_seed(3)
    b = 2
    src = torch.rand(b, 3, H, W, generator=g)
    depth0 = 3.0 + 4.0 * torch.rand(b, 1, H, W, generator=g)
    depth0[0, 0, :2, :3] = float("nan")  # invalid target depth
    depth0[1, 0, -2:, :4] = -1.0
    T0 = make_transform(so3_exp(torch.tensor([[0.01, -0.02, 0.005], [0.0, 0.03, -0.01]])),
                        torch.tensor([[0.1, 0.0, -0.8], [-0.05, 0.02, 0.6]]))
    Kb = K.float().expand(b, 3, 3).contiguous()
    out = []
    for fn in (inverse_warp, compiled_inverse_warp):
        depth, T = depth0.clone().requires_grad_(True), T0.clone().requires_grad_(True)
        warped, valid = fn(src, depth, T, Kb)
        (warped * torch.linspace(0, 1, W)).sum().backward()
        out.append((warped.detach(), valid, torch.nan_to_num(depth.grad), T.grad))
    (w_e, v_e, dd_e, dT_e), (w_c, v_c, dd_c, dT_c) = out
    assert torch.equal(v_c, v_e) and 0 < float(v_e.mean()) < 1
    torch.testing.assert_close(w_c, w_e, rtol=0, atol=1e-6)  # measured: identical here
    torch.testing.assert_close(dd_c, dd_e, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(dT_c, dT_e, rtol=1e-5, atol=1e-4)  # measured: 1.5e-5 of 386
    with pytest.raises(GeometryError, match="padding_mode"):
        compiled_inverse_warp(src, depth0, T0, Kb, padding_mode="reflect")
