"""The bounded, time-ordered IMU ring buffer."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.estimator import ImuBuffer, PushStatus

G = np.zeros(3)
A = np.array([0.0, 0.0, 9.8])


def filled(n: int, capacity: int = 100, step: int = 10) -> ImuBuffer:
    buf = ImuBuffer(capacity, jump_ns=1000)
    for i in range(n):
        assert buf.push(i * step, G + i, A) is PushStatus.ACCEPTED
    return buf


def test_rejects_nonfinite_duplicate_and_out_of_order() -> None:
    buf = filled(5)  # stamps 0..40
    assert buf.push(50, np.array([np.nan, 0, 0]), A) is PushStatus.NONFINITE
    assert buf.push(50, G, np.array([0, np.inf, 0])) is PushStatus.NONFINITE
    assert buf.push(40, G, A) is PushStatus.DUPLICATE
    assert buf.push(35, G, A) is PushStatus.OUT_OF_ORDER
    assert buf.push(50, np.zeros(2), A) is PushStatus.NONFINITE  # wrong shape counts as malformed
    assert len(buf) == 5 and buf.newest_ns == 40


def test_capacity_bound_drops_oldest_and_keeps_order() -> None:
    buf = filled(250, capacity=100)
    assert len(buf) == 100
    assert buf.overflow == 150
    assert buf.oldest_ns == 1500 and buf.newest_ns == 2490
    w = buf.window(1500, 2490)
    assert w is not None
    assert np.all(np.diff(w.stamps_ns) == 10)
    np.testing.assert_array_equal(w.gyro[:, 0], np.arange(150, 250))


def test_backwards_jump_clears_and_keeps_new_sample() -> None:
    buf = filled(5)
    assert buf.push(40 - 5000, G, A) is PushStatus.JUMP
    assert len(buf) == 1 and buf.newest_ns == -4960


def test_window_brackets_interval_and_reports_gaps() -> None:
    buf = filled(11)  # 0..100
    w = buf.window(15, 55)
    assert w is not None
    np.testing.assert_array_equal(w.stamps_ns, [10, 20, 30, 40, 50, 60])
    assert w.max_gap_s == pytest.approx(10e-9)
    w = buf.window(20, 50)  # exact hits need no extra neighbours
    assert w is not None
    np.testing.assert_array_equal(w.stamps_ns, [20, 30, 40, 50])
    assert buf.window(15, 105) is None  # not covered yet
    assert buf.window(-5, 50) is None  # starts before the buffer
    assert buf.covers(100) and not buf.covers(101)
    with pytest.raises(ValueError, match="t0_ns < t1_ns"):
        buf.window(50, 50)


def test_discard_before_keeps_interpolation_neighbour() -> None:
    buf = filled(11)
    buf.discard_before(55)
    assert buf.oldest_ns == 50
    w = buf.window(55, 100)
    assert w is not None and w.stamps_ns[0] == 50
    acc = buf.mean_accel(50, 100)
    assert acc is not None
    np.testing.assert_allclose(acc, A)
    assert buf.mean_accel(200, 300) is None


def test_compaction_keeps_contents() -> None:
    buf = ImuBuffer(4, jump_ns=10**9)
    for i in range(40):  # wraps the 2x storage many times
        buf.push(i, G + i, A)
        if i >= 3:
            w = buf.window(i - 3, i)
            assert w is not None
            np.testing.assert_array_equal(w.gyro[:, 1], np.arange(i - 3, i + 1))


def test_window_rotation_matches_the_training_preintegration() -> None:
    """The node's gyro rotation for a derotating pose net (ImuWindow.rotation) equals the training
    path's preintegrated delta_R on the same samples (frame times between IMU samples, a bias)."""
    import torch

    from dynadepth_core.imu.interval import slice_interval
    from dynadepth_core.imu.preintegration import preintegrate_interval

    rng = np.random.default_rng(3)
    buf = ImuBuffer(500, jump_ns=10**9)
    stamps = np.arange(0, 300) * 5_000_000  # 200 Hz
    gyro = np.stack([0.8 * np.sin(0.01 * stamps * 1e-6 + p) for p in (0.0, 1.0, 2.0)], 1)
    gyro = gyro + 0.01 * rng.normal(size=(300, 3))
    for t, g in zip(stamps, gyro):
        buf.push(int(t), g, A)
    t0, t1 = 101_234_567, 201_234_567  # 0.1 s, between samples
    bias = np.array([0.01, -0.02, 0.005])
    w = buf.window(t0, t1)
    assert w is not None
    R = w.rotation(t0, t1, bias)
    iv = slice_interval(torch.from_numpy(w.stamps_ns), torch.from_numpy(w.gyro), torch.from_numpy(w.accel), t0, t1)
    pre = preintegrate_interval(iv, bias_gyro=torch.from_numpy(bias)[None])
    ref = pre.delta_R[0].double().numpy()
    assert np.linalg.norm(R - ref) < 2e-4, (R, ref)
    assert np.linalg.norm(R - np.eye(3)) > 0.05
