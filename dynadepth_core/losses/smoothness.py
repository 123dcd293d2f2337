"""Edge-aware disparity smoothness on mean-normalised disparity (monodepth2; paper's L_s).

``L_s = mean(|d_x d*| exp(-|d_x I|) + |d_y d*| exp(-|d_y I|))`` with ``d* = d / mean(d)`` per image,
so the term does not push the disparity towards zero (Wang et al., CVPR 2018). In the total loss it
is weighted by ``lambda_1 / 2^s`` at decoder scale s (paper Sec. 4.1: lambda_1 = 1e-3).
"""

from __future__ import annotations

import torch

from dynadepth_core.losses.errors import LossError


def edge_aware_smoothness(disp: torch.Tensor, img: torch.Tensor) -> torch.Tensor:
    """disp (B, 1, H, W), img (B, 3, H, W) at the same resolution -> scalar loss."""
    if disp.dim() != 4 or disp.shape[1] != 1 or img.dim() != 4 or img.shape[-2:] != disp.shape[-2:]:
        raise LossError(
            f"smoothness needs disp (B,1,H,W) and img (B,C,H,W) of equal H, W; got {tuple(disp.shape)}, "
            f"{tuple(img.shape)}"
        )
    d = disp / disp.mean(dim=(2, 3), keepdim=True).clamp_min(1e-7)
    grad_d_x = (d[:, :, :, :-1] - d[:, :, :, 1:]).abs()
    grad_d_y = (d[:, :, :-1, :] - d[:, :, 1:, :]).abs()
    grad_i_x = (img[:, :, :, :-1] - img[:, :, :, 1:]).abs().mean(1, keepdim=True)
    grad_i_y = (img[:, :, :-1, :] - img[:, :, 1:, :]).abs().mean(1, keepdim=True)
    return (grad_d_x * torch.exp(-grad_i_x)).mean() + (grad_d_y * torch.exp(-grad_i_y)).mean()
