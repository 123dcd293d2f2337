"""The photometric error with the hand-derived backward equals autograd's through the plain formula."""

from __future__ import annotations

import pytest
import torch

from dynadepth_core.losses import LossError, photometric_error
from dynadepth_core.losses.fast_photometric import photometric_error_with_analytic_backward


def _pair(dtype: torch.dtype, shape: tuple[int, ...] = (2, 3, 7, 9), seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(*shape, generator=g, dtype=dtype)
    y = (x + 0.2 * torch.rand(*shape, generator=g, dtype=dtype)).clamp(0, 1)
    return x, y, torch.rand(shape[0], 1, *shape[2:], generator=g, dtype=dtype)


@pytest.mark.parametrize("which", ["pred", "both", "target"])
def test_the_analytic_gradient_matches_autograd_of_the_plain_formula(which: str) -> None:
    x, y, g = _pair(torch.float64)
    grads = []
    for fn in (photometric_error, lambda a, b: photometric_error_with_analytic_backward(a, b, compiled=False)):
        a = x.clone().requires_grad_(which in ("pred", "both"))
        b = y.clone().requires_grad_(which in ("target", "both"))
        out = fn(a, b)
        (out * g).sum().backward()
        grads.append((out.detach(), a.grad, b.grad))
    (ref, rdx, rdy), (got, dx, dy) = grads
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-14)
    for r, d in ((rdx, dx), (rdy, dy)):
        assert (r is None) == (d is None)
        if r is not None:
            torch.testing.assert_close(d, r, rtol=1e-10, atol=1e-12)


def test_gradcheck_including_the_borders_and_the_clamp() -> None:
    x, y, _ = _pair(torch.float64, (1, 2, 4, 5), seed=1)
    y = y.clone()
    y[0, 0, :2, :2] = 1.0 - x[0, 0, :2, :2]  # anticorrelated patch: SSIM < 0, the clamp near its edge
    assert torch.autograd.gradcheck(
        lambda a, b: photometric_error_with_analytic_backward(a, b, 0.85, compiled=False),
        (x.requires_grad_(True), y.requires_grad_(True)),
    )


def test_compiled_float32_matches_the_plain_formula() -> None:
    x, y, g = _pair(torch.float32, (2, 3, 24, 40), seed=2)
    outs = []
    for fn in (photometric_error, photometric_error_with_analytic_backward):
        a, b = x.clone().requires_grad_(True), y.clone().requires_grad_(True)
        out = fn(a, b)
        (out * g).sum().backward()
        outs.append((out.detach(), a.grad, b.grad))
    for r, d in zip(outs[0], outs[1], strict=True):
        torch.testing.assert_close(d, r, rtol=1e-5, atol=1e-6)


def test_alpha_zero_small_images_and_bad_input_take_the_plain_path_or_fail_clearly() -> None:
    x, y, _ = _pair(torch.float32)
    l1 = photometric_error_with_analytic_backward(x, y, 0.0, compiled=False)
    assert torch.equal(l1, photometric_error(x, y, 0.0))
    with pytest.raises(LossError, match="alpha"):
        photometric_error_with_analytic_backward(x, y, 1.5, compiled=False)
    with pytest.raises(LossError, match="equal shape"):
        photometric_error_with_analytic_backward(x, y[..., :-1], compiled=False)
    for fn in (photometric_error, photometric_error_with_analytic_backward):  # one row: no 3x3 window to reflect
        with pytest.raises(LossError, match="at least 2 x 2"):
            fn(x[..., :1, :], y[..., :1, :])
    assert torch.equal(photometric_error_with_analytic_backward(x[..., :1, :], y[..., :1, :], 0.0),
                       photometric_error(x[..., :1, :], y[..., :1, :], 0.0))
