"""The DynaDepth-specific terms: IMU photometric loss, cross-sensor consistency, L_vg, and the total.

* ``L_photo^IMU`` (paper Eq. 6): the photometric loss of the target frame reconstructed from the
  sources with the *EKF-fused* (or, EKF off, the IMU-preintegrated) metric ego-motion. It is the
  term that carries the IMU's absolute scale into the depth net. Same per-pixel minimum and
  auto-mask as the vision term (:func:`photometric_term`).
* ``L_photo^cons`` (paper Eq. 8): photometric error between the source warped with the pose-net
  motion and the source warped with the fused motion, per-pixel minimum over the sources.
* ``L_vg`` (paper Sec. 3.3 and the original code): ``| |v| - speed | + | |g| - 9.8087 |``, L1 on
  the norms of the predicted velocity (against GNSS speed) and gravity.
* ``L_total = L_vis + lambda_1 L_s + lambda_2 L_IMU + lambda_3 L_cons + lambda_4 L_vg``
  (paper's total loss), with lambda = (1e-3, 0.5, 0.01, 1e-3).
* ``L_gc`` (not the paper's; Bian et al., "Unsupervised Scale-consistent Depth and Ego-motion Learning
  from Monocular Video", NeurIPS 2019): the target's depth carried into a source view against the
  source's own predicted depth there, ``|z_t->s - D_s(p)| / (z_t->s + D_s(p))``, so that the net's depth
  level agrees from frame to frame. Weight ``geometry`` (default 0: off, nothing computed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from dynadepth_core.geometry.camera import backproject
from dynadepth_core.geometry.warp import inverse_warp
from dynadepth_core.losses.errors import LossError
from dynadepth_core.losses.photometric import masked_mean, min_reprojection, photometric_error

ErrorFn = Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor]
"""``(pred (B,C,H,W), target, alpha) -> (B,1,H,W)``: :func:`photometric_error` or a compiled copy."""

GRAVITY_NORM_VG = 9.8087
"""|g| used by the original's L_vg (m/s^2)."""


@dataclass(frozen=True)
class LossWeights:
    """lambda_1..lambda_4 of the paper's total loss (Sec. 4.1) and the SSIM/L1 mix alpha."""

    smoothness: float = 1e-3
    imu_photo: float = 0.5
    consistency: float = 0.01
    vg: float = 1e-3
    ssim_alpha: float = 0.85
    geometry: float = 0.0
    occlusion: float = 0.0


def geometry_consistency(
    depth_tgt: torch.Tensor, depth_src: torch.Tensor, T_src_tgt: torch.Tensor, K: torch.Tensor,
) -> torch.Tensor:
    """``L_gc`` of one source (module docstring): the mean over the target pixels that land inside the
    source image of ``|z - D_s(p)| / (z + D_s(p))``, with ``z`` the depth of the target's point in the
    source camera and ``D_s(p)`` the source depth sampled (bilinear) where it projects.
    depth_tgt, depth_src (B, 1, H, W) [m]; T_src_tgt (B, 4, 4); K (B, 3, 3)."""
    b, _, h, w = depth_tgt.shape
    sampled, valid = inverse_warp(depth_src, depth_tgt, T_src_tgt, K, padding_mode="border")
    pts = backproject(torch.nan_to_num(depth_tgt, nan=0.0, posinf=0.0, neginf=0.0), K).reshape(b, 3, h * w)
    T = T_src_tgt.to(pts.dtype)
    z = (T[:, 2:3, :3] @ pts + T[:, 2:3, 3:4]).reshape(b, 1, h, w)
    ok = valid * (z > 1e-3) * (sampled > 1e-3)
    diff = (z - sampled).abs() / (z + sampled).clamp_min(1e-6)
    return masked_mean(diff * ok, ok)


def photometric_term(
    target: torch.Tensor,
    warped: list[torch.Tensor],
    valids: list[torch.Tensor] | None,
    identity_errors: list[torch.Tensor] | None,
    alpha: float = 0.85,
    error_fn: ErrorFn = photometric_error,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Min-reprojection photometric loss of ``target`` (B,3,H,W) from warped sources (each (B,3,H,W)).

    Returns ``(scalar loss, mask (B,1,H,W))``. Used for both L_photo^vis and L_photo^IMU (Eq. 6).
    """
    errors = [error_fn(w, target, alpha) for w in warped]
    best, mask = min_reprojection(errors, valids, identity_errors)
    return masked_mean(best, mask), mask


def consistency_term(
    warped_pose: list[torch.Tensor],
    warped_fused: list[torch.Tensor],
    valids_pose: list[torch.Tensor] | None = None,
    valids_fused: list[torch.Tensor] | None = None,
    alpha: float = 0.85,
    error_fn: ErrorFn = photometric_error,
) -> torch.Tensor:
    """Paper Eq. 8: per-pixel min over sources of L(warp with pose net, warp with fused motion)."""
    if len(warped_pose) != len(warped_fused) or not warped_pose:
        raise LossError("consistency_term needs the same non-zero number of pose-net and fused warps")
    errors = [error_fn(a, b, alpha) for a, b in zip(warped_pose, warped_fused)]
    valids = None
    if valids_pose is not None and valids_fused is not None:
        valids = [a * b for a, b in zip(valids_pose, valids_fused)]
    best, mask = min_reprojection(errors, valids, None)
    return masked_mean(best, mask)


def vg_loss(v: torch.Tensor, g: torch.Tensor, speed: torch.Tensor | None) -> torch.Tensor:
    """L_vg: mean over the batch of ``| |v| - speed |`` (where speed is finite) + ``| |g| - 9.8087 |``.

    v, g: (B, 3) [m/s], [m/s^2]; speed: (B,) [m/s] or None (NaN = no GNSS speed for that sample).
    """
    if v.shape != g.shape or v.dim() != 2 or v.shape[1] != 3:
        raise LossError(f"vg_loss needs v and g of shape (B, 3), got {tuple(v.shape)}, {tuple(g.shape)}")
    loss = (g.norm(dim=1) - GRAVITY_NORM_VG).abs().mean()
    if speed is not None:
        if speed.shape != v.shape[:1]:
            raise LossError(f"speed must be (B,) = {tuple(v.shape[:1])}, got {tuple(speed.shape)}")
        ok = torch.isfinite(speed)
        if bool(ok.any()):
            loss = loss + (v[ok].norm(dim=1) - speed[ok].to(v.dtype)).abs().mean()
    return loss


def total_loss(
    terms: dict[str, torch.Tensor], weights: LossWeights, imu_photo: bool = True, consistency: bool = True,
    vg: bool = True,
) -> torch.Tensor:
    """The paper's total loss, ``L_vis + l1 L_s + l2 L_IMU + l3 L_cons + l4 L_vg`` (Sec. 4.1).

    ``terms``: scalar tensors ``vis``, ``smooth``, ``imu``, ``cons``, ``vg`` (averaged over the
    decoder scales); the switches drop a term (paper Table 3 ablations).
    """
    missing = [k for k in ("vis", "smooth") if k not in terms]
    if missing:
        raise LossError(f"total_loss needs the terms {missing}")
    total = terms["vis"] + weights.smoothness * terms["smooth"]
    if imu_photo:
        total = total + weights.imu_photo * terms["imu"]
    if consistency:
        total = total + weights.consistency * terms["cons"]
    if vg:
        total = total + weights.vg * terms["vg"]
    if weights.geometry > 0 and "gc" in terms:
        total = total + weights.geometry * terms["gc"]
    if weights.occlusion > 0 and "occ" in terms:
        total = total + weights.occlusion * terms["occ"]
    return total
