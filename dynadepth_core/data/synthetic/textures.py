"""Procedural surface patterns as functions of surface coordinates, box-filtered per sample.

Everything is torch float32 on flat (N,) tensors. Patterns are *pre-filtered* over the sample's
footprint on the surface ``fp`` [m] (distance x pixel angle / cos(incidence)), so far-away bricks
and joints fade to their mean colour instead of aliasing (the supersampling then only has to
smooth silhouettes):

* :func:`stripe` is the exact box filter of a periodic 0/1 line pattern: the integral of the
  indicator over [s - fp/2, s + fp/2] divided by fp (closed form via ``floor``).
* :class:`ValueNoise` is lattice value noise with smoothstep interpolation; :meth:`ValueNoise.fbm`
  sums octaves and drops the ones whose wavelength is below ~2 footprints (a cheap mip-map).
"""

from __future__ import annotations

import torch


def _cum_stripe(s: torch.Tensor, period: float | torch.Tensor, width: float | torch.Tensor) -> torch.Tensor:
    """Integral from 0 to ``s`` of the indicator ``(s mod period) < width``."""
    q = torch.floor(s / period)
    return q * width + torch.minimum(s - q * period, torch.as_tensor(width, dtype=s.dtype))


def stripe(
    s: torch.Tensor, period: float | torch.Tensor, width: float | torch.Tensor, fp: torch.Tensor
) -> torch.Tensor:
    """Coverage in [0, 1] of lines ``[k period, k period + width)`` over a footprint ``fp`` (N,)."""
    h = 0.5 * fp.clamp(min=1e-4)
    return ((_cum_stripe(s + h, period, width) - _cum_stripe(s - h, period, width)) / (2 * h)).clamp(0.0, 1.0)


def box_coverage(s: torch.Tensor, lo: float | torch.Tensor, hi: float | torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """Coverage in [0, 1] of the interval [lo, hi] over a footprint ``fp`` centred at ``s`` (N,)."""
    h = 0.5 * fp.clamp(min=1e-4)
    lo_t = torch.as_tensor(lo, dtype=s.dtype)
    hi_t = torch.as_tensor(hi, dtype=s.dtype)
    return ((torch.minimum(s + h, hi_t) - torch.maximum(s - h, lo_t)).clamp(min=0.0) / (2 * h)).clamp(0.0, 1.0)


class ValueNoise:
    """Tileable 2-D value noise in [-1, 1] on a 256 x 256 lattice (one per seed)."""

    SIZE = 256

    def __init__(self, seed: int) -> None:
        g = torch.Generator().manual_seed(int(seed) & 0x7FFFFFFF)
        n = self.SIZE
        table = torch.rand(n, n, generator=g) * 2 - 1
        # Each row holds the 4 lattice corners of a cell (v, u), (v, u+1), (v+1, u), (v+1, u+1):
        # one gather per sample instead of four.
        self.corners = (
            torch.stack((table, table.roll(-1, 1), table.roll(-1, 0), table.roll((-1, -1), (0, 1))), -1)
            .reshape(n * n, 4)
            .contiguous()
        )

    def sample(self, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Noise at lattice coordinates (u, v) (N,) each -> (N,)."""
        fu, fv = torch.floor(u), torch.floor(v)
        tu, tv = u - fu, v - fv
        tu = tu * tu * (3 - 2 * tu)
        tv = tv * tv * (3 - 2 * tv)
        m = self.SIZE - 1
        cell = ((fv.to(torch.int64) & m) << 8) | (fu.to(torch.int64) & m)
        c = self.corners.index_select(0, cell)  # (N, 4); index_select is ~3x faster than c[cell]
        a = torch.lerp(c[:, 0], c[:, 1], tu)
        b = torch.lerp(c[:, 2], c[:, 3], tu)
        return torch.lerp(a, b, tv)

    def fbm(
        self,
        u: torch.Tensor,
        v: torch.Tensor,
        base_wavelength: float,
        octaves: int,
        fp: torch.Tensor,
        gain: float = 0.55,
    ) -> torch.Tensor:
        """Sum of ``octaves`` octaves (wavelength halving) at surface coords [m]; about [-1, 1]."""
        out = torch.zeros_like(u)
        amp, lam, total = 1.0, base_wavelength, 0.0
        for k in range(octaves):
            # Fade an octave out as its wavelength approaches two footprints (pre-filtering).
            w = (lam / (2.0 * fp) - 1.0).clamp(0.0, 1.0)
            off = 37.0 * k
            out = out + amp * w * self.sample(u / lam + off, v / lam - off)
            total += amp
            amp *= gain
            lam *= 0.5
        return out / total
