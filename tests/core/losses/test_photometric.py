"""Photometric error, min reprojection, auto-masking, smoothness, consistency and L_vg on hand-made inputs."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from dynadepth_core.geometry.warp import inverse_warp
from dynadepth_core.losses import (
    LossError,
    consistency_term,
    edge_aware_smoothness,
    masked_mean,
    min_reprojection,
    photometric_error,
    photometric_term,
    ssim_dissimilarity,
    vg_loss,
)


def texture(b: int = 1, h: int = 32, w: int = 64, seed: int = 0) -> torch.Tensor:
    """A smooth random texture in [0, 1] (blurred noise, so sub-pixel sampling is well behaved)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(b, 3, h // 4, w // 4, generator=g)
    return F.interpolate(x, size=(h, w), mode="bicubic", align_corners=False).clamp(0, 1)


def test_identical_images_give_zero_error() -> None:
    img = texture()
    assert float(photometric_error(img, img).abs().max()) < 1e-6
    assert float(ssim_dissimilarity(img, img).max()) < 1e-6
    loss, mask = photometric_term(img, [img, img], None, None)
    assert float(loss) < 1e-6 and float(mask.mean()) == 1.0


def test_photometric_error_hand_value() -> None:
    a = torch.zeros(1, 3, 8, 8)
    b = torch.full((1, 3, 8, 8), 0.5)
    # flat images: L1 = 0.5; SSIM = (2 mu_a mu_b + C1)/(mu_a^2 + mu_b^2 + C1) with mu_a = 0
    c1 = 0.01**2
    ssim = c1 / (0.25 + c1)
    expected = 0.85 * (1 - ssim) / 2 + 0.15 * 0.5
    torch.testing.assert_close(photometric_error(a, b), torch.full((1, 1, 8, 8), expected))
    with pytest.raises(LossError, match="equal shape"):
        photometric_error(a, b[:, :, :4])


def test_known_shift_is_recovered_by_the_warp() -> None:
    """target(u) = source(u + 2 px): a camera translation t_x = 2 z / f_x [m] explains it best."""
    src = texture(h=32, w=64)
    tgt = torch.roll(src, shifts=-2, dims=-1)
    fx, depth_m = 40.0, 10.0
    K = torch.tensor([[[fx, 0.0, 31.5], [0.0, fx, 15.5], [0.0, 0.0, 1.0]]])
    depth = torch.full((1, 1, 32, 64), depth_m)
    losses = {}
    for tx in (0.0, 0.25, 0.5, 0.75, 1.0):
        T_src_tgt = torch.eye(4)[None].clone()
        T_src_tgt[0, 0, 3] = tx
        warped, valid = inverse_warp(src, depth, T_src_tgt, K)
        valid[..., -3:] = 0  # the rolled-in columns are not a shift of the scene
        losses[tx] = float(photometric_term(tgt, [warped], [valid], None)[0])
    assert min(losses, key=lambda k: losses[k]) == pytest.approx(2 * depth_m / fx)
    assert losses[0.5] < 1e-4 < losses[0.25]


def test_min_reprojection_and_auto_mask() -> None:
    e1 = torch.tensor([[[[0.1, 0.5, 0.3, 0.9]]]])
    e2 = torch.tensor([[[[0.2, 0.4, 0.6, 0.8]]]])
    best, mask = min_reprojection([e1, e2])
    torch.testing.assert_close(best, torch.tensor([[[[0.1, 0.4, 0.3, 0.8]]]]))
    # invalid pixels cannot win; all-invalid pixels are masked out
    v1 = torch.tensor([[[[0.0, 1.0, 0.0, 0.0]]]])
    v2 = torch.tensor([[[[1.0, 1.0, 1.0, 0.0]]]])
    best, mask = min_reprojection([e1, e2], [v1, v2])
    torch.testing.assert_close(best[..., :3], torch.tensor([[[[0.2, 0.4, 0.6]]]]))
    assert mask.tolist() == [[[[1.0, 1.0, 1.0, 0.0]]]]
    # auto-mask: a static pixel (identity error below every reprojection) is dropped; ties go to the warp
    ident = torch.tensor([[[[0.05, 0.4, 0.3, 0.1]]]])
    _, mask = min_reprojection([e1, e2], None, [ident])
    assert mask.tolist() == [[[[0.0, 1.0, 1.0, 0.0]]]]
    assert float(masked_mean(best, torch.zeros_like(best))) == 0.0


def test_smoothness_is_edge_aware_and_scale_free() -> None:
    disp = torch.ones(1, 1, 16, 16)
    flat = torch.zeros(1, 3, 16, 16)
    assert float(edge_aware_smoothness(disp, flat)) == 0.0
    step = disp.clone()
    step[..., 8:] = 2.0
    edge = flat.clone()
    edge[..., 8:] = 1.0
    on_flat = float(edge_aware_smoothness(step, flat))
    assert float(edge_aware_smoothness(step, edge)) == pytest.approx(on_flat * torch.exp(torch.tensor(-1.0)).item())
    # mean-normalised: scaling the disparity does not change the loss
    assert float(edge_aware_smoothness(10 * step, flat)) == pytest.approx(on_flat)


def test_consistency_is_zero_for_identical_warps_and_positive_otherwise() -> None:
    a, b = texture(seed=1), texture(seed=2)
    assert float(consistency_term([a, b], [a, b])) < 1e-6
    assert float(consistency_term([a, b], [b, a])) > 0.05
    with pytest.raises(LossError, match="same non-zero number"):
        consistency_term([a], [a, b])


def test_vg_loss_hand_values() -> None:
    v = torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 6.0]])
    g = torch.tensor([[0.0, -9.8087, 0.0], [0.0, -10.0, 0.0]])
    speed = torch.tensor([5.0, 5.0])
    # sample 0 exact; sample 1: |6 - 5| = 1 and |10 - 9.8087| = 0.1913
    assert float(vg_loss(v, g, speed)) == pytest.approx((0.1913 / 2) + (1.0 / 2), abs=1e-5)
    # no GNSS speed: only the gravity norm term
    assert float(vg_loss(v, g, torch.tensor([float("nan")] * 2))) == pytest.approx(0.1913 / 2, abs=1e-5)
