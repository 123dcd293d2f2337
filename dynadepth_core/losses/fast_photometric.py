"""The photometric error of :func:`.photometric.photometric_error` with a hand-derived backward, compiled (issue #17).

``torch.compile`` of the plain formula spends most of its time on the reflection padding: inductor fuses the pad
into every consumer and recomputes the reflected indices, so the stencil loops do not vectorize (a forward of a
6 x 3 x 96 x 320 pair took ~4 ms where its arithmetic and memory traffic need well under 1). Here the two 1-pixel
reflection pads run eagerly (ATen, ~0.04 ms), inductor compiles the rest as plain shifted slices, and the backward
is written out instead of derived by autograd through the box filters.

**The backward.** Per channel, with the padded images ``X``, ``Y`` and the 3x3 means ``mu_x = B(X)``, ``mu_y``,
``e_xx = B(X^2)``, ``e_yy``, ``e_xy = B(XY)`` (``B``: the valid 3x3 mean), SSIM is ``S = A1 A2 / (B1 B2)`` with
``A1 = 2 mu_x mu_y + C1``, ``A2 = 2 (e_xy - mu_x mu_y) + C2``, ``B1 = mu_x^2 + mu_y^2 + C1``,
``B2 = (e_xx - mu_x^2) + (e_yy - mu_y^2) + C2``, and the error is
``alpha mean_c(clamp((1 - S) / 2, 0, 1)) + (1 - alpha) mean_c(|x - y|)``. For an upstream gradient ``g`` the
SSIM part's gradient with respect to ``S`` is ``g_S = -alpha g / (2 C)`` where the clamp passes it, and

    dS/dmu_x = 2 [mu_y (A2 - A1) / (B1 B2) - mu_x S (1/B1 - 1/B2)],   dS/de_xx = -S / B2,   dS/de_xy = 2 A1 / (B1 B2)

(``mu_y``, ``e_yy`` alike with x and y exchanged). The means are linear in ``X``, ``X^2``, ``XY``, so

    dL/dX = B^T(g_S dS/dmu_x) + 2 X B^T(g_S dS/de_xx) + Y B^T(g_S dS/de_xy)

with ``B^T`` the adjoint of the valid 3x3 mean (a zero-padded 3x3 sum / 9), and the reflection pad's adjoint
(ATen's ``reflection_pad2d_backward``) takes ``dL/dX`` back to the image. The L1 part adds
``(1 - alpha) g sign(x - y) / C``. Values equal autograd's through the plain formula to float32 rounding (tests).

Measured (docs/PERFORMANCE.md, twenty-seventh session): in a training step of ``train_cpu.yaml``, 12-13 ms of
~350 (per-step interleaved A/B); forward alone 4 ms -> 0.6-0.9 ms, forward + backward of a two-input call
12.5 -> 8.9 ms.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F

from dynadepth_core.compiled import CompiledOrEager
from dynadepth_core.losses.errors import LossError
from dynadepth_core.losses.photometric import SSIM_C1, SSIM_C2, _box3, _check_pair, photometric_error

__all__ = ["fast_photometric_error", "photometric_error_with_analytic_backward"]

_PAD = [1, 1, 1, 1]


def _means(px: torch.Tensor, py: torch.Tensor) -> tuple[torch.Tensor, ...]:
    return _box3(px), _box3(py), _box3(px * px), _box3(py * py), _box3(px * py)


def _ssim_terms(px: torch.Tensor, py: torch.Tensor) -> tuple[torch.Tensor, ...]:
    mu_x, mu_y, e_xx, e_yy, e_xy = _means(px, py)
    a1 = 2 * mu_x * mu_y + SSIM_C1
    a2 = 2 * (e_xy - mu_x * mu_y) + SSIM_C2
    b1 = mu_x * mu_x + mu_y * mu_y + SSIM_C1
    b2 = (e_xx - mu_x * mu_x) + (e_yy - mu_y * mu_y) + SSIM_C2
    return mu_x, mu_y, a1, a2, b1, b2


def _forward(px: torch.Tensor, py: torch.Tensor, x: torch.Tensor, y: torch.Tensor, alpha: float) -> torch.Tensor:
    """Padded pair ``px, py (B, C, H+2, W+2)`` and the pair itself -> the error ``(B, 1, H, W)``."""
    _, _, a1, a2, b1, b2 = _ssim_terms(px, py)
    d = torch.clamp((1 - a1 * a2 / (b1 * b2)) / 2, 0.0, 1.0)
    return alpha * d.mean(dim=1, keepdim=True) + (1 - alpha) * (x - y).abs().mean(dim=1, keepdim=True)


def _mean_adjoint(g: torch.Tensor) -> torch.Tensor:
    """Adjoint of the valid 3x3 sum (``_box3`` without its 1/9): ``(.., H, W)`` -> ``(.., H+2, W+2)``."""
    gp = F.pad(g, (2, 2, 2, 2))
    h = gp[..., :, :-2] + gp[..., :, 1:-1] + gp[..., :, 2:]
    return h[..., :-2, :] + h[..., 1:-1, :] + h[..., 2:, :]


def _backward(
    px: torch.Tensor, py: torch.Tensor, x: torch.Tensor, y: torch.Tensor, g: torch.Tensor, alpha: float, need_y: bool
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """The module docstring's gradient: ``(dL/dpx, dL/dpy or None, the L1 part's dL/dx)``."""
    c = x.shape[1]
    mu_x, mu_y, a1, a2, b1, b2 = _ssim_terms(px, py)
    q = b1 * b2
    s = a1 * a2 / q
    d = (1 - s) / 2
    g_s = torch.where((d >= 0) & (d <= 1), g * (-0.5 * alpha / c), 0.0)  # clamp's gradient: inclusive bounds
    t = s * (1 / b1 - 1 / b2)
    u = (a2 - a1) / q
    ee = _mean_adjoint((-1.0 / 9.0) * g_s * s / b2)
    exy = _mean_adjoint((2.0 / 9.0) * g_s * a1 / q)
    l1 = g * ((1 - alpha) / c) * torch.sign(x - y)
    dpx = _mean_adjoint((2.0 / 9.0) * g_s * (mu_y * u - mu_x * t)) + 2 * px * ee + py * exy
    if not need_y:
        return dpx, None, l1
    dpy = _mean_adjoint((2.0 / 9.0) * g_s * (mu_x * u - mu_y * t)) + 2 * py * ee + px * exy
    return dpx, dpy, l1


# compiled at the first call (importing this module compiles nothing); eager where compiling fails
_COMPILED = (CompiledOrEager(_forward, "the photometric error"),
             CompiledOrEager(_backward, "the photometric error's backward"))


def _kernels(compiled: bool) -> tuple[Callable[..., Any], Callable[..., Any]]:
    return _COMPILED if compiled else (_forward, _backward)


class _PhotometricError(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, y: torch.Tensor, alpha: float, compiled: bool) -> torch.Tensor:
        px = F.pad(x, (1, 1, 1, 1), mode="reflect")
        py = F.pad(y, (1, 1, 1, 1), mode="reflect")
        ctx.save_for_backward(px, py, x, y)
        ctx.alpha, ctx.compiled = alpha, compiled
        return _kernels(compiled)[0](px, py, x, y, alpha)

    @staticmethod
    def backward(ctx: Any, g: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None, None, None]:
        px, py, x, y = ctx.saved_tensors
        need_x, need_y = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        dpx, dpy, l1 = _kernels(ctx.compiled)[1](px, py, x, y, g.contiguous(), ctx.alpha, need_y)
        dx = torch.ops.aten.reflection_pad2d_backward(dpx, x, _PAD) + l1 if need_x else None
        dy = torch.ops.aten.reflection_pad2d_backward(dpy, y, _PAD) - l1 if need_y and dpy is not None else None
        return dx, dy, None, None


def photometric_error_with_analytic_backward(
    pred: torch.Tensor, target: torch.Tensor, alpha: float = 0.85, compiled: bool = True
) -> torch.Tensor:
    """:func:`~dynadepth_core.losses.photometric.photometric_error` (paper Eq. 7), the same values, computed as
    the module docstring says; ``compiled=False`` runs the same formulas eagerly (tests, no C++ compiler).

    pred, target: (B, C, H, W) with H, W >= 2 -> (B, 1, H, W); gradients for whichever of them require one."""
    _check_pair(pred, target, "photometric_error")
    if not 0.0 <= alpha <= 1.0:
        raise LossError(f"photometric alpha must be in [0, 1], got {alpha}")
    if alpha == 0.0 or min(pred.shape[-2:]) < 2:  # L1 alone; reflection needs 2 pixels (the plain path's error)
        return photometric_error(pred, target, alpha)
    return _PhotometricError.apply(pred, target, float(alpha), compiled)


def fast_photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float = 0.85) -> torch.Tensor:
    """The training step's photometric error with ``run.compile_losses`` (``StepOptions.error_fn``)."""
    return photometric_error_with_analytic_backward(pred, target, alpha, compiled=True)
