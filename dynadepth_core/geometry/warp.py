"""Differentiable inverse warp: reconstruct a target view by sampling a source image.

Each target pixel ``y`` with depth ``z`` is backprojected, moved into the source camera by
``T_src_tgt`` and projected: ``y_src ~ K (R_src_tgt z K^-1 y + p_src_tgt)`` (paper Eq. 6's
``K R K^-1 y + K p / z`` after multiplying by z). The source image is then sampled bilinearly at
``y_src`` (monodepth2-style backwarping; Jaderberg et al. 2015 spatial transformer sampling).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dynadepth_core.compiled import CompiledOrEager
from dynadepth_core.geometry.camera import backproject, project
from dynadepth_core.geometry.errors import GeometryError

__all__ = ["inverse_warp", "pixel_to_grid", "rotate_view", "warp_grid"]

PADDING_MODES = ("border", "zeros")


def pixel_to_grid(pix: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixel-centre coordinates ``(B, H, W, 2)`` -> ``grid_sample`` coordinates for
    ``align_corners=False`` (pixel ``j``'s centre at ``(2 j + 1) / W - 1``)."""
    scale = torch.tensor([2.0 / width, 2.0 / height], dtype=pix.dtype, device=pix.device)
    return (pix + 0.5) * scale - 1.0


def _check_warp_inputs(src: torch.Tensor, depth_tgt: torch.Tensor, T_src_tgt: torch.Tensor, K: torch.Tensor) -> None:
    if src.ndim != 4 or depth_tgt.ndim != 4 or depth_tgt.shape[1] != 1:
        raise GeometryError(
            f"inverse_warp needs src (B, C, H, W) and depth_tgt (B, 1, H, W); got "
            f"{tuple(src.shape)}, {tuple(depth_tgt.shape)}"
        )
    b, _, h, w = src.shape
    if depth_tgt.shape != (b, 1, h, w) or T_src_tgt.shape != (b, 4, 4) or K.shape != (b, 3, 3):
        raise GeometryError(
            f"inverse_warp shapes disagree: src {tuple(src.shape)}, depth_tgt {tuple(depth_tgt.shape)}, "
            f"T_src_tgt {tuple(T_src_tgt.shape)} (want (B, 4, 4)), K {tuple(K.shape)} (want (B, 3, 3))"
        )


def inverse_warp(
    src: torch.Tensor,
    depth_tgt: torch.Tensor,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    padding_mode: str = "border",
    min_depth: float = 1e-3,
    compiled: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample ``src (B, C, H, W)`` at the projection of every target pixel.

    Args:
        src: source image (B, C, H, W).
        depth_tgt: target depth (B, 1, H, W) [m]; non-positive or non-finite depth is invalid.
        T_src_tgt: (B, 4, 4) maps target-frame points into the source frame. To reconstruct
            frame k from frame k+1 pass ``T_ck1_ck = transform_inverse(T_ck_ck1)``.
        K: (B, 3, 3) intrinsics of both views (same camera).
        padding_mode: ``"border"`` or ``"zeros"`` for samples outside the source image.
        min_depth: points with depth below this [m] in either view count as invalid.
        compiled: the geometry (:func:`warp_grid`) through ``torch.compile`` (the training step's warps with
            ``run.compile_losses``; eager where compiling fails); the sampling stays ATen's ``grid_sample``. The
            same values to float32 rounding (tests); 16-20 ms of a ~390 ms bf16 training step's four warps,
            forward and backward (docs/PERFORMANCE.md, twenty-seventh session).

    Returns:
        ``warped (B, C, H, W)`` and ``valid (B, 1, H, W)`` float (1 where the target depth is
        positive, the point lies in front of the source camera and projects inside the source
        image area ``[-0.5, W-0.5] x [-0.5, H-0.5]`` in pixel-centre coordinates).
    """
    if padding_mode not in PADDING_MODES:
        raise GeometryError(f"padding_mode must be one of {PADDING_MODES}, got {padding_mode!r}")
    _check_warp_inputs(src, depth_tgt, T_src_tgt, K)
    grid, valid = (_COMPILED_GRID if compiled else warp_grid)(depth_tgt, T_src_tgt, K, min_depth)
    warped = F.grid_sample(src, grid.to(src.dtype), mode="bilinear", padding_mode=padding_mode, align_corners=False)
    return warped, valid.to(src.dtype)


def warp_grid(
    depth_tgt: torch.Tensor, T_src_tgt: torch.Tensor, K: torch.Tensor, min_depth: float = 1e-3
) -> tuple[torch.Tensor, torch.Tensor]:
    """The geometry of :func:`inverse_warp` (inputs already checked): the ``grid_sample`` grid (B, H, W, 2) of
    every target pixel's projection into the source, and ``valid`` (B, 1, H, W) bool.

    Per item the 3x3 ``A = K R K^-1`` and ``c = K p`` (``T_src_tgt = [R | p]``), then per pixel ``y = (u, v, 1)``
    with depth ``z``: ``K (R z K^-1 y + p) = z A y + c`` (paper Eq. 6 times z; its third row is the source depth as
    K's is ``(0, 0, 1)``). Pixel-wise arithmetic only, so ``torch.compile`` fuses it into one loop
    (``inverse_warp(..., compiled=True)``); eagerly it is also faster than backprojecting and projecting through batched
    matrix products (9.4 against 12.6 ms forward + backward for 6 x 96 x 320, twenty-seventh session)."""
    b, _, h, w = depth_tgt.shape
    finite = torch.isfinite(depth_tgt)
    depth = torch.where(finite, depth_tgt, torch.zeros_like(depth_tgt))
    K_ = K.to(depth.dtype)
    T = T_src_tgt.to(depth.dtype)
    A = K_ @ T[:, :3, :3] @ torch.linalg.inv(K_)  # (B, 3, 3)
    c = (K_ @ T[:, :3, 3:4])[..., 0]  # (B, 3)
    u = torch.arange(w, dtype=depth.dtype, device=depth.device).view(1, 1, 1, w)  # pixel centres
    v = torch.arange(h, dtype=depth.dtype, device=depth.device).view(1, 1, h, 1)

    def row(i: int) -> torch.Tensor:  # (B, 1, H, W)
        a = A[:, i].reshape(b, 3, 1, 1)
        return depth * (a[:, 0:1] * u + a[:, 1:2] * v + a[:, 2:3]) + c[:, i].reshape(b, 1, 1, 1)

    x_h, y_h, z_src = row(0), row(1), row(2)
    # |z| < min_depth divides by min_depth with z's sign so the values stay finite (those points are masked)
    sign = torch.where(z_src < 0, -torch.ones_like(z_src), torch.ones_like(z_src))
    z_safe = torch.where(z_src.abs() < min_depth, sign * min_depth, z_src)
    pix = torch.stack((x_h / z_safe, y_h / z_safe), -1)[:, 0]  # (B, H, W, 2) source pixel coordinates
    # In-image = inside the image area (pixel edges, grid in [-1, 1] for align_corners=False).
    inside = (pix[..., 0] >= -0.5) & (pix[..., 0] <= w - 0.5) & (pix[..., 1] >= -0.5) & (pix[..., 1] <= h - 0.5)
    in_front = finite & (depth > min_depth) & (z_src > min_depth)
    valid = in_front & inside[:, None]
    grid = pixel_to_grid(pix, h, w)
    # Points behind either camera get a grid far outside, so they sample padding, not garbage.
    grid = torch.where(~in_front[:, 0, :, :, None], torch.full_like(grid, -2.0), grid)
    return grid, valid


_COMPILED_GRID = CompiledOrEager(warp_grid, "the warps' geometry")  # built at the first call (inverse_warp)


def rotate_view(img: torch.Tensor, K: torch.Tensor, R_img_new: torch.Tensor) -> torch.Tensor:
    """The view a camera at ``img``'s centre sees when turned to new axes, by the infinite homography.

    ``R_img_new (B, 3, 3)`` maps directions in the new axes into ``img``'s camera axes; every output
    pixel ``y`` samples ``img (B, C, H, W)`` bilinearly at ``K R_img_new K^-1 y`` (pure rotation needs no
    depth). Outside ``img`` and behind its camera the output is 0. ``K (B, 3, 3)`` at ``img``'s size.

    The pose net's gyro-derotated input (``ModelConfig.pose_derotate``): frame b turned into frame a's
    orientation is ``rotate_view(img_b, K, R_ab^T)`` with ``R_ab = R_{c_a c_b}`` from the gyro, so the pair
    differs only by the translation the net is asked for.
    """
    if img.ndim != 4 or K.shape != (img.shape[0], 3, 3) or R_img_new.shape != (img.shape[0], 3, 3):
        raise GeometryError(
            f"rotate_view needs img (B, C, H, W), K and R_img_new (B, 3, 3); got {tuple(img.shape)}, "
            f"{tuple(K.shape)}, {tuple(R_img_new.shape)}"
        )
    b, _, h, w = img.shape
    dtype = torch.float32 if img.dtype in (torch.float16, torch.bfloat16) else img.dtype
    rays = backproject(torch.ones(b, 1, h, w, dtype=dtype, device=img.device), K.to(dtype))
    turned = (R_img_new.to(dtype) @ rays.reshape(b, 3, h * w)).reshape(b, 3, h, w)
    pix, z = project(turned, K.to(dtype), eps=1e-6)
    grid = pixel_to_grid(pix, h, w)
    grid = torch.where((z[:, 0, :, :, None] > 1e-6), grid, torch.full_like(grid, -2.0))
    # sampled in float32 at least: a bf16 grid would be ~0.6 px coarse at 320 px
    out = F.grid_sample(img.to(dtype), grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out.to(img.dtype)
