"""Photometric reconstruction error with per-pixel minimum and auto-masking (paper Eq. 6-7).

``L(I, I') = alpha (1 - SSIM(I, I')) / 2 + (1 - alpha) |I - I'|_1`` with alpha = 0.85 and a 3x3
SSIM window (paper Eq. 7, after monodepth2). Over the source frames delta in {-1, +1} the per-pixel
minimum is taken (monodepth2's "minimum reprojection"), and pixels where an *unwarped* source
already matches better than every warped one are masked out ("auto-masking": static camera,
objects moving with the camera). Pixels whose reprojection leaves the source image (``valid`` =
0 from the warp) cannot win the minimum.

All functions are pure and batched: images ``(B, C, H, W)``, error maps ``(B, 1, H, W)``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dynadepth_core.losses.errors import LossError

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
INVALID_ERROR = 1.0e3
"""Error assigned to pixels that project outside the source image, so another source wins the minimum."""
IDENTITY_TIE_OFFSET = 1.0e-5
"""Added to the unwarped ("identity") errors so exact ties go to the reprojection (deterministic,
instead of monodepth2's random 1e-5 noise)."""


def _check_pair(a: torch.Tensor, b: torch.Tensor, name: str) -> None:
    if a.dim() != 4 or a.shape != b.shape:
        raise LossError(
            f"{name}: expected two (B, C, H, W) tensors of equal shape, got {tuple(a.shape)}, {tuple(b.shape)}"
        )


def _box3(x: torch.Tensor) -> torch.Tensor:
    """3x3 mean of a padded (B, C, H+2, W+2) tensor -> (B, C, H, W), as two separable sums
    (about 3x faster than ``avg_pool2d`` on CPU, identical values)."""
    h = x[..., :, :-2] + x[..., :, 1:-1] + x[..., :, 2:]
    return (h[..., :-2, :] + h[..., 1:-1, :] + h[..., 2:, :]) * (1.0 / 9.0)


def ssim_dissimilarity(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``(1 - SSIM(x, y)) / 2`` per pixel and channel, clamped to [0, 1], 3x3 window with reflection padding.

    x, y: (B, C, H, W) in [0, 1] -> (B, C, H, W).
    """
    _check_pair(x, y, "ssim")
    if min(x.shape[-2:]) < 2:
        raise LossError(f"ssim: its 3x3 window reflects one pixel at the borders and needs images of at least 2 x 2 "
                        f"pixels, got {tuple(x.shape[-2:])}; use a larger image (or photometric alpha 0, L1 only)")
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = _box3(x)
    mu_y = _box3(y)
    sigma_x = _box3(x * x) - mu_x * mu_x
    sigma_y = _box3(y * y) - mu_y * mu_y
    sigma_xy = _box3(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return torch.clamp((1 - num / den) / 2, 0.0, 1.0)


def photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float = 0.85) -> torch.Tensor:
    """Paper Eq. 7: ``alpha * SSIM term + (1 - alpha) * L1``, averaged over channels.

    pred, target: (B, C, H, W) -> (B, 1, H, W). Zero where the images are identical.
    """
    _check_pair(pred, target, "photometric_error")
    if not 0.0 <= alpha <= 1.0:
        raise LossError(f"photometric alpha must be in [0, 1], got {alpha}")
    l1 = (pred - target).abs().mean(dim=1, keepdim=True)
    if alpha == 0.0:
        return l1
    return alpha * ssim_dissimilarity(pred, target).mean(dim=1, keepdim=True) + (1 - alpha) * l1


def min_reprojection(
    errors: list[torch.Tensor],
    valids: list[torch.Tensor] | None = None,
    identity_errors: list[torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel minimum over source frames, with auto-masking.

    errors: one (B, 1, H, W) error map per source (warped source vs target); valids: matching
    (B, 1, H, W) {0, 1} masks from the warp (None = all valid); identity_errors: the error of each
    *unwarped* source vs the target (None disables auto-masking).

    Returns ``(min_error (B,1,H,W), mask (B,1,H,W) float)``: ``mask`` is 1 where a valid warped source
    won the minimum. Use :func:`masked_mean` to reduce.
    """
    if not errors:
        raise LossError("min_reprojection needs at least one source error map")
    shape = errors[0].shape
    if any(e.shape != shape for e in errors) or len(shape) != 4 or shape[1] != 1:
        raise LossError(f"error maps must all be (B, 1, H, W) of one shape, got {[tuple(e.shape) for e in errors]}")
    stacked = []
    for i, e in enumerate(errors):
        if valids is not None:
            e = torch.where(valids[i] > 0.5, e, torch.full_like(e, INVALID_ERROR))
        stacked.append(e)
    reproj = torch.cat(stacked, dim=1)
    best, _ = reproj.min(dim=1, keepdim=True)
    mask = (best < INVALID_ERROR).to(best.dtype)
    if identity_errors is not None:
        ident = torch.cat([e + IDENTITY_TIE_OFFSET for e in identity_errors], dim=1).min(dim=1, keepdim=True)[0]
        mask = mask * (best < ident).to(best.dtype)
    return best, mask


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` over pixels where ``mask`` is 1 (0 if none), same shapes -> scalar."""
    if values.shape != mask.shape:
        raise LossError(f"masked_mean: values {tuple(values.shape)} and mask {tuple(mask.shape)} differ in shape")
    return (values * mask).sum() / mask.sum().clamp_min(1.0)
