"""Pinhole camera: intrinsics scaling for resized images, backprojection and projection.

Pixel convention: ``(u, v)`` = (column, row) with the *centre* of pixel ``(i, j)`` at ``u = j``,
``v = i`` (OpenCV, ROS ``CameraInfo``). Points are in the camera optical frame (x right, y down,
z forward) in metres; depth is the z coordinate (not the ray length).
"""

from __future__ import annotations

import torch

from dynadepth_core.geometry.errors import GeometryError

__all__ = ["backproject", "pixel_grid", "project", "resize_intrinsics", "scale_intrinsics"]


def _check_K(K: torch.Tensor) -> None:
    if K.shape[-2:] != (3, 3):
        raise GeometryError(f"K must have shape (..., 3, 3), got {tuple(K.shape)}")


def scale_intrinsics(K: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """Scale rows of ``K (..., 3, 3)``: ``fx, skew, cx`` by ``sx`` and ``fy, cy`` by ``sy``.

    This is the plain scaling for coordinates measured from the image corner (e.g. monodepth2's
    normalised intrinsics times the image size). For resizing an image with pixel-centre
    coordinates use :func:`resize_intrinsics`, which also shifts by half a pixel.
    """
    _check_K(K)
    if not (sx > 0 and sy > 0):
        raise GeometryError(f"intrinsics scale factors must be positive, got sx={sx}, sy={sy}")
    scale = torch.tensor([sx, sy, 1.0], dtype=K.dtype, device=K.device)
    return K * scale[:, None]


def resize_intrinsics(
    K: torch.Tensor, size_from: tuple[int, int], size_to: tuple[int, int], half_pixel: bool = True
) -> torch.Tensor:
    """Intrinsics after resizing an image from ``(h0, w0)`` to ``(h1, w1)``.

    With ``half_pixel`` (default; matches ``cv2.resize`` and ``F.interpolate(align_corners=False)``)
    pixel edges map onto pixel edges, so ``c' = (c + 0.5) s - 0.5`` and ``f' = f s``.
    ``half_pixel=False`` is :func:`scale_intrinsics` with ``s = w1 / w0``, ``h1 / h0``.
    """
    _check_K(K)
    (h0, w0), (h1, w1) = size_from, size_to
    if min(h0, w0, h1, w1) <= 0:
        raise GeometryError(f"image sizes must be positive, got {size_from} -> {size_to}")
    sx, sy = w1 / w0, h1 / h0
    K1 = scale_intrinsics(K, sx, sy)
    if half_pixel:
        shift = torch.zeros(3, 3, dtype=K.dtype, device=K.device)
        shift[0, 2], shift[1, 2] = 0.5 * (sx - 1), 0.5 * (sy - 1)
        K1 = K1 + shift
    return K1


def pixel_grid(height: int, width: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Homogeneous pixel centres ``(3, H, W)``: rows ``u`` (column), ``v`` (row), 1."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack((u, v, torch.ones_like(u)), 0)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Points in the camera frame ``(B, 3, H, W)`` from ``depth (B, 1, H, W)`` [m] and ``K (B, 3, 3)``.

    ``X = depth * K^-1 [u, v, 1]^T`` for every pixel centre.
    """
    _check_K(K)
    if depth.ndim != 4 or depth.shape[1] != 1 or K.ndim != 3 or K.shape[0] != depth.shape[0]:
        raise GeometryError(
            f"backproject needs depth (B, 1, H, W) and K (B, 3, 3); got {tuple(depth.shape)}, {tuple(K.shape)}"
        )
    b, _, h, w = depth.shape
    pix = pixel_grid(h, w, depth.dtype, depth.device).reshape(3, h * w)
    rays = torch.linalg.inv(K.to(depth.dtype)) @ pix  # (B, 3, H*W)
    return rays.reshape(b, 3, h, w) * depth


def project(
    points: torch.Tensor, K: torch.Tensor, eps: float = 1e-6
) -> tuple[torch.Tensor, torch.Tensor]:
    """Project ``points (B, 3, H, W)`` (camera frame, m) with ``K (B, 3, 3)``.

    Returns ``pix (B, H, W, 2)`` as ``(u, v)`` pixel coordinates and ``z (B, 1, H, W)``. Where
    ``|z| < eps`` the division uses ``eps`` (with z's sign) so values stay finite; callers mask
    such points with ``z > eps``.
    """
    _check_K(K)
    if points.ndim != 4 or points.shape[1] != 3 or K.ndim != 3 or K.shape[0] != points.shape[0]:
        raise GeometryError(
            f"project needs points (B, 3, H, W) and K (B, 3, 3); got {tuple(points.shape)}, {tuple(K.shape)}"
        )
    b, _, h, w = points.shape
    cam = K.to(points.dtype) @ points.reshape(b, 3, h * w)
    z = cam[:, 2:3]
    sign = torch.where(z < 0, -torch.ones_like(z), torch.ones_like(z))
    z_safe = torch.where(z.abs() < eps, sign * eps, z)
    uv = cam[:, :2] / z_safe
    return uv.reshape(b, 2, h, w).permute(0, 2, 3, 1), points[:, 2:3]
