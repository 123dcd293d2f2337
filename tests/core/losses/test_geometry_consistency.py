"""L_gc (losses.geometry_consistency): zero for depths that agree, the relative depth gap where they do not."""

from __future__ import annotations

import pytest
import torch

from dynadepth_core.losses import geometry_consistency


def _scene(b: int = 2, h: int = 24, w: int = 32) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    K = torch.tensor([[30.0, 0.0, w / 2], [0.0, 30.0, h / 2], [0.0, 0.0, 1.0]]).expand(b, 3, 3).clone()
    depth_t = torch.full((b, 1, h, w), 10.0)  # a wall 10 m ahead of the target camera
    T = torch.eye(4).expand(b, 4, 4).clone()
    T[:, 2, 3] = -0.5  # the source camera 0.5 m closer to the wall: x_src = x_tgt - (0, 0, 0.5)
    return depth_t, T, K


def test_depths_that_agree_give_zero_and_a_scaled_source_its_relative_gap() -> None:
    depth_t, T, K = _scene()
    depth_s = torch.full_like(depth_t, 9.5)  # the same wall seen from the source: 10 - 0.5 m
    assert float(geometry_consistency(depth_t, depth_s, T, K)) == pytest.approx(0.0, abs=1e-6)
    gap = float(geometry_consistency(depth_t, depth_s * 1.1, T, K))
    assert gap == pytest.approx(0.95 / 19.95, rel=1e-4)  # |9.5 - 10.45| / (9.5 + 10.45)
    # symmetric in the level: the target 10 % too far against the right source is as bad
    assert float(geometry_consistency(depth_t * 1.1, depth_s, T, K)) > 0.04


def test_the_gradient_reaches_both_depths() -> None:
    depth_t, T, K = _scene()
    d_t = depth_t.clone().requires_grad_(True)
    d_s = (torch.full_like(depth_t, 9.5) * 1.05).requires_grad_(True)
    geometry_consistency(d_t, d_s, T, K).backward()
    assert d_t.grad is not None and d_s.grad is not None
    assert float(d_s.grad.sum()) > 0 > float(d_t.grad.sum())  # source too far: shrink it, grow the target
