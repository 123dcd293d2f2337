"""Cut the IMU samples of a frame interval [t0, t1] out of a stream, with interpolated endpoints.

DESIGN.md §6 pitfall 6: the original code matched IMU stamps to frame stamps exactly; here the
values at ``t0_ns`` and ``t1_ns`` are linearly interpolated from the neighbouring samples, so the
integral covers exactly the frame interval whatever the two clocks' phases.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from dynadepth_core.imu.errors import ImuError
from dynadepth_core.imu.types import ImuInterval

__all__ = ["as_stream", "slice_interval", "stack_intervals"]

ArrayLike = torch.Tensor | np.ndarray | Sequence[float] | Sequence[Sequence[float]]


def _to_tensor(x: ArrayLike, name: str, like: torch.Tensor | None = None) -> torch.Tensor:
    t = x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x))
    if like is not None:
        t = t.to(device=like.device)
    if not (t.is_floating_point() or name == "stamps_ns"):
        t = t.to(torch.float64)
    return t


def as_stream(
    stamps_ns: ArrayLike, gyro: ArrayLike, accel: ArrayLike
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Validate and convert one IMU stream: stamps_ns (M,) int64, gyro (M, 3), accel (M, 3).

    numpy inputs become tensors (float64 stays float64); accel takes gyro's dtype and device.
    Raises :class:`ImuError` on wrong shapes, non-integer stamps, decreasing stamps or NaN/inf.
    Equal consecutive stamps (duplicates) are allowed: they integrate to nothing (dt = 0).
    """
    g = _to_tensor(gyro, "gyro")
    a = _to_tensor(accel, "accel", g).to(g.dtype)
    s = _to_tensor(stamps_ns, "stamps_ns", g)
    if s.is_floating_point():
        raise ImuError("stamps_ns must be integer nanoseconds (int64), got floating point: use int(t_s * 1e9)")
    s = s.to(torch.int64)
    if s.ndim != 1 or g.shape != (s.shape[0], 3) or a.shape != (s.shape[0], 3):
        raise ImuError(
            f"IMU stream shapes must be stamps_ns (M,), gyro (M, 3), accel (M, 3); got "
            f"{tuple(s.shape)}, {tuple(g.shape)}, {tuple(a.shape)}"
        )
    if s.numel() > 1 and bool((s[1:] < s[:-1]).any()):
        i = int(torch.nonzero(s[1:] < s[:-1])[0, 0])
        raise ImuError(
            f"IMU stamps are not sorted: sample {i + 1} ({int(s[i + 1])} ns) is before sample {i} "
            f"({int(s[i])} ns); sort the stream by stamp first"
        )
    finite = torch.isfinite(g).all(-1) & torch.isfinite(a).all(-1)
    if not bool(finite.all()):
        i = int(torch.nonzero(~finite)[0, 0])
        raise ImuError(
            f"IMU sample {i} (stamp {int(s[i])} ns) has NaN/inf gyro or accel values; drop or repair it"
        )
    return s, g, a


def _interp_at(s: torch.Tensor, x: torch.Tensor, t_ns: int) -> torch.Tensor:
    """Linear interpolation of ``x (M, 3)`` at ``t_ns`` inside ``[s[0], s[-1]]``."""
    t = torch.tensor(t_ns, dtype=torch.int64, device=s.device)
    hi = int(torch.searchsorted(s, t, right=False))  # first index with s >= t
    if hi < s.numel() and int(s[hi]) == t_ns:
        return x[hi]
    lo = hi - 1
    span = float(s[hi] - s[lo])  # > 0: s[lo] < t < s[hi]
    w = float(t_ns - int(s[lo])) / span
    return x[lo] * (1 - w) + x[hi] * w


def slice_interval(
    stamps_ns: ArrayLike,
    gyro: ArrayLike,
    accel: ArrayLike,
    t0_ns: int,
    t1_ns: int,
    pad_to: int | None = None,
    max_extrapolation_ns: int = 0,
) -> ImuInterval:
    """The samples of ``[t0_ns, t1_ns]`` with interpolated endpoints, as an :class:`ImuInterval` (B=1).

    Args:
        stamps_ns: (M,) int64 ns (sensor clock), non-decreasing (duplicates allowed).
        gyro: (M, 3) rad/s; accel: (M, 3) m/s^2 specific force, IMU frame.
        t0_ns, t1_ns: interval ends, ``t0_ns <= t1_ns``.
        pad_to: pad (repeating the last sample, mask False) to this many samples.
        max_extrapolation_ns: allow the stream to start after ``t0_ns`` / end before ``t1_ns`` by
            at most this much, holding the end sample (default 0: the stream must cover it).

    Returns:
        ImuInterval with stamps_ns (1, N), gyro/accel (1, N, 3), mask (1, N); the first sample is at
        ``t0_ns`` and the last valid one at ``t1_ns``, the stream's samples strictly inside in between.
    """
    s, g, a = as_stream(stamps_ns, gyro, accel)
    t0_ns, t1_ns = int(t0_ns), int(t1_ns)
    if t1_ns < t0_ns:
        raise ImuError(f"interval end t1_ns={t1_ns} is before its start t0_ns={t0_ns}")
    if s.numel() == 0:
        raise ImuError("the IMU stream is empty: no samples to integrate")
    first, last = int(s[0]), int(s[-1])
    if first - t0_ns > max_extrapolation_ns or t1_ns - last > max_extrapolation_ns:
        raise ImuError(
            f"IMU samples [{first}, {last}] ns do not cover the interval [{t0_ns}, {t1_ns}] ns; "
            "pass samples before t0 and after t1 (or raise max_extrapolation_ns)"
        )
    inside = (s > t0_ns) & (s < t1_ns)
    st_in, g_in, a_in = s[inside], g[inside], a[inside]

    def at(t_ns: int, x: torch.Tensor) -> torch.Tensor:
        clamped = min(max(t_ns, first), last)
        return _interp_at(s, x, clamped)

    stamps = torch.cat(
        (torch.tensor([t0_ns], device=s.device), st_in, torch.tensor([t1_ns], device=s.device))
    ).to(torch.int64)
    g_all = torch.cat((at(t0_ns, g)[None], g_in, at(t1_ns, g)[None]))
    a_all = torch.cat((at(t0_ns, a)[None], a_in, at(t1_ns, a)[None]))
    n = stamps.numel()
    mask = torch.ones(n, dtype=torch.bool, device=s.device)
    if pad_to is not None:
        if pad_to < n:
            raise ImuError(
                f"interval [{t0_ns}, {t1_ns}] ns holds {n} samples (with endpoints) > pad_to={pad_to}; "
                "raise max_imu_samples / pad_to"
            )
        extra = pad_to - n
        stamps = torch.cat((stamps, stamps[-1:].expand(extra)))
        g_all = torch.cat((g_all, g_all[-1:].expand(extra, 3)))
        a_all = torch.cat((a_all, a_all[-1:].expand(extra, 3)))
        mask = torch.cat((mask, torch.zeros(extra, dtype=torch.bool, device=s.device)))
    return ImuInterval(stamps[None], g_all[None], a_all[None], mask[None])


def _pad_batch(x: torch.Tensor, n: int) -> torch.Tensor:
    """Pad (B, N, ...) to (B, n, ...) by repeating the last sample."""
    extra = n - x.shape[1]
    if extra == 0:
        return x
    return torch.cat((x, x[:, -1:].expand(x.shape[0], extra, *x.shape[2:])), 1)


def stack_intervals(intervals: Sequence[ImuInterval]) -> ImuInterval:
    """Concatenate intervals ((N,) unbatched or (B_i, N_i)) into one (sum B_i, max N_i) batch.

    Shorter ones are padded with their last valid sample and mask False (integrates to nothing).
    """
    if len(intervals) == 0:
        raise ImuError("stack_intervals needs at least one ImuInterval")
    parts: list[ImuInterval] = []
    for iv in intervals:
        if iv.stamps_ns.ndim == 1:
            iv = ImuInterval(iv.stamps_ns[None], iv.gyro[None], iv.accel[None], iv.mask[None])
        if iv.stamps_ns.ndim != 2:
            raise ImuError(f"ImuInterval stamps_ns must be (N,) or (B, N), got {tuple(iv.stamps_ns.shape)}")
        parts.append(iv)
    n = max(iv.stamps_ns.shape[1] for iv in parts)
    return ImuInterval(
        torch.cat([_pad_batch(iv.stamps_ns, n) for iv in parts]),
        torch.cat([_pad_batch(iv.gyro, n) for iv in parts]),
        torch.cat([_pad_batch(iv.accel, n) for iv in parts]),
        torch.cat([_pad_batch(iv.mask, n) & (torch.arange(n, device=iv.mask.device) < iv.mask.shape[1])
                   for iv in parts]),
    )
