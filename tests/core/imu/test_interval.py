"""Interval slicing with interpolated endpoints, padding and stacking."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.imu import ImuError, slice_interval, stack_intervals


def _stream() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    stamps = np.array([0, 10, 20, 30, 40], dtype=np.int64) * 1_000_000
    gyro = np.arange(15, dtype=np.float64).reshape(5, 3)
    accel = -np.arange(15, dtype=np.float64).reshape(5, 3)
    return stamps, gyro, accel


def test_endpoints_are_interpolated() -> None:
    s, g, a = _stream()
    iv = slice_interval(s, g, a, 5_000_000, 32_500_000)
    assert iv.stamps_ns.tolist() == [[5_000_000, 10_000_000, 20_000_000, 30_000_000, 32_500_000]]
    assert iv.gyro[0, 0].tolist() == [1.5, 2.5, 3.5]  # halfway between samples 0 and 1
    assert iv.gyro[0, -1].tolist() == pytest.approx([9.75, 10.75, 11.75])
    assert iv.accel[0, -1].tolist() == pytest.approx([-9.75, -10.75, -11.75])
    assert iv.mask.all() and iv.gyro.dtype == torch.float64
    assert iv.dt()[0].tolist() == pytest.approx([0.005, 0.01, 0.01, 0.0025])


def test_endpoints_on_samples_are_not_duplicated() -> None:
    s, g, a = _stream()
    iv = slice_interval(s, g, a, 10_000_000, 30_000_000)
    assert iv.stamps_ns.tolist() == [[10_000_000, 20_000_000, 30_000_000]]
    assert torch.equal(iv.gyro[0], torch.as_tensor(g[1:4]))


def test_pad_and_stack() -> None:
    s, g, a = _stream()
    first = slice_interval(s, g, a, 0, 40_000_000, pad_to=7)
    assert first.mask.tolist() == [[True] * 5 + [False] * 2]
    assert first.stamps_ns[0, -1] == 40_000_000 and first.dt()[0, -2:].tolist() == [0.0, 0.0]
    second = slice_interval(s, g, a, 12_000_000, 18_000_000)
    both = stack_intervals([first, second])
    assert both.stamps_ns.shape == (2, 7) and both.gyro.shape == (2, 7, 3)
    assert both.mask.sum(1).tolist() == [5, 2]
    assert both.dt().sum(1).tolist() == pytest.approx([0.04, 0.006])
    with pytest.raises(ImuError, match=r"holds 5 samples .* > pad_to=3"):
        slice_interval(s, g, a, 0, 40_000_000, pad_to=3)
    with pytest.raises(ImuError, match="at least one"):
        stack_intervals([])


def test_coverage_and_order_errors() -> None:
    s, g, a = _stream()
    with pytest.raises(ImuError, match="do not cover"):
        slice_interval(s, g, a, -1, 20_000_000)
    held = slice_interval(s, g, a, -1_000_000, 20_000_000, max_extrapolation_ns=2_000_000)
    assert torch.equal(held.gyro[0, 0], torch.as_tensor(g[0]))
    with pytest.raises(ImuError, match="before its start"):
        slice_interval(s, g, a, 20_000_000, 10_000_000)
    with pytest.raises(ImuError, match="shapes must be"):
        slice_interval(s, g[:, :2], a, 0, 10)
    with pytest.raises(ImuError, match="empty"):
        slice_interval(s[:0], g[:0], a[:0], 0, 10)
    bad = a.copy()
    bad[3, 0] = np.inf
    with pytest.raises(ImuError, match=r"sample 3 .*NaN/inf"):
        slice_interval(s, g, bad, 0, 10)


def test_duplicate_stamps_interpolate_safely() -> None:
    s = np.array([0, 10, 10, 20], dtype=np.int64)
    g = np.array([[0.0] * 3, [1.0] * 3, [1.0] * 3, [3.0] * 3])
    iv = slice_interval(s, g, g, 10, 15)
    assert iv.gyro[0, 0].tolist() == [1.0] * 3 and iv.gyro[0, 1].tolist() == [2.0] * 3
    assert torch.isfinite(iv.gyro).all()
