"""A bounded, time-ordered IMU buffer that never blocks (the node's IMU callback calls it at 1 kHz).

Samples live in preallocated numpy arrays of twice the capacity: appending is O(1); when the end
is reached the live part is moved to the front once (amortised O(1)); when full, the oldest sample
is dropped (counted as overflow). Windows are found with ``np.searchsorted`` (no Python loops).

Rejected samples (counted, never raised, because a sensor driver hiccup must not stop the node):
non-finite values, a stamp equal to the newest (duplicate), a stamp older than the newest
(out of order). A stamp older than the newest by more than ``jump_ns`` is not "out of order" but a
time jump (bag loop, clock reset): the buffer is cleared, the sample kept, and the caller told.

Thread safety: one lock guards every method, held only for array copies (microseconds).
"""

from __future__ import annotations

import enum
import threading
from dataclasses import dataclass

import numpy as np

from dynadepth_core.geometry.so3_np import so3_exp


class PushStatus(enum.Enum):
    """Outcome of :meth:`ImuBuffer.push`."""

    ACCEPTED = "accepted"
    NONFINITE = "nonfinite"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    JUMP = "jump"  # accepted after clearing the buffer: time went backwards by more than jump_ns


@dataclass
class ImuWindow:
    """IMU samples covering a time window (copies).

    stamps_ns (M,) int64 sorted; gyro (M, 3) rad/s; accel (M, 3) m/s^2; max_gap_s: the largest
    spacing between consecutive samples in float64 seconds.
    """

    stamps_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    max_gap_s: float

    def rotation(self, t0_ns: int, t1_ns: int, bias_gyro: np.ndarray | None = None) -> np.ndarray:
        """The gyro's ``R_{b(t0) b(t1)}`` (3, 3) over ``[t0_ns, t1_ns]``: each sample spacing clipped to
        the interval, integrated at the mean of its two end rates (linear interpolation), bias removed."""
        R = np.eye(3)
        b = np.zeros(3) if bias_gyro is None else np.asarray(bias_gyro, np.float64)
        s = self.stamps_ns
        for i in range(s.shape[0] - 1):
            lo, hi = max(int(s[i]), t0_ns), min(int(s[i + 1]), t1_ns)
            if hi <= lo:
                continue
            span = float(s[i + 1] - s[i])
            w_lo, w_hi = (lo - int(s[i])) / span, (hi - int(s[i])) / span
            g0, g1 = self.gyro[i].astype(np.float64), self.gyro[i + 1].astype(np.float64)
            rate = g0 + 0.5 * (w_lo + w_hi) * (g1 - g0) - b  # the mean rate over [lo, hi]
            R = R @ so3_exp(rate * ((hi - lo) * 1e-9))
        return R


class ImuBuffer:
    """Bounded ring of IMU samples (stamps int ns on the IMU clock, gyro rad/s, accel m/s^2).

    capacity: the most samples kept (oldest dropped first); jump_ns: backwards step treated as a
    time jump (clears) rather than an out-of-order sample (rejected).
    """

    def __init__(self, capacity: int, jump_ns: int) -> None:
        if capacity < 2:
            raise ValueError(f"ImuBuffer capacity must be >= 2, got {capacity}")
        self.capacity = int(capacity)
        self.jump_ns = int(jump_ns)
        self._stamps = np.zeros(2 * self.capacity, dtype=np.int64)
        self._data = np.zeros((2 * self.capacity, 6), dtype=np.float64)  # [gyro, accel]
        self._start = 0
        self._end = 0
        self._lock = threading.Lock()
        self.overflow = 0

    def __len__(self) -> int:
        return self._end - self._start

    @property
    def newest_ns(self) -> int | None:
        """Stamp of the newest sample, or None when empty."""
        with self._lock:
            return int(self._stamps[self._end - 1]) if self._end > self._start else None

    @property
    def oldest_ns(self) -> int | None:
        """Stamp of the oldest sample, or None when empty."""
        with self._lock:
            return int(self._stamps[self._start]) if self._end > self._start else None

    def clear(self) -> None:
        """Drop every sample."""
        with self._lock:
            self._start = self._end = 0

    def push(self, stamp_ns: int, gyro: np.ndarray, accel: np.ndarray) -> PushStatus:
        """Append one sample; gyro (3,) rad/s and accel (3,) m/s^2 in the IMU frame. Never blocks long."""
        g = np.asarray(gyro, dtype=np.float64).reshape(-1)
        a = np.asarray(accel, dtype=np.float64).reshape(-1)
        if g.shape != (3,) or a.shape != (3,) or not (np.isfinite(g).all() and np.isfinite(a).all()):
            return PushStatus.NONFINITE
        stamp = int(stamp_ns)
        status = PushStatus.ACCEPTED
        with self._lock:
            if self._end > self._start:
                newest = int(self._stamps[self._end - 1])
                if stamp == newest:
                    return PushStatus.DUPLICATE
                if stamp < newest:
                    if newest - stamp <= self.jump_ns:
                        return PushStatus.OUT_OF_ORDER
                    self._start = self._end = 0
                    status = PushStatus.JUMP
            if self._end == self._stamps.shape[0]:
                n = self._end - self._start
                self._stamps[:n] = self._stamps[self._start : self._end]
                self._data[:n] = self._data[self._start : self._end]
                self._start, self._end = 0, n
            self._stamps[self._end] = stamp
            self._data[self._end, :3] = g
            self._data[self._end, 3:] = a
            self._end += 1
            if self._end - self._start > self.capacity:
                self._start += 1
                self.overflow += 1
        return status

    def covers(self, t_ns: int) -> bool:
        """True when a sample at or after ``t_ns`` exists (so ``t_ns`` can be interpolated)."""
        newest = self.newest_ns
        return newest is not None and newest >= t_ns

    def window(self, t0_ns: int, t1_ns: int) -> ImuWindow | None:
        """Samples bracketing ``[t0_ns, t1_ns]``: the last one at/before t0 through the first at/after t1.

        None when the buffer does not reach back to ``t0_ns`` or forward to ``t1_ns``.
        """
        if t1_ns <= t0_ns:
            raise ValueError(f"window needs t0_ns < t1_ns, got [{t0_ns}, {t1_ns}]")
        with self._lock:
            stamps = self._stamps[self._start : self._end]
            if stamps.shape[0] < 2 or stamps[0] > t0_ns or stamps[-1] < t1_ns:
                return None
            i0 = int(np.searchsorted(stamps, t0_ns, side="right")) - 1
            i1 = int(np.searchsorted(stamps, t1_ns, side="left")) + 1
            s = stamps[i0:i1].copy()
            d = self._data[self._start + i0 : self._start + i1].copy()
        gaps = np.diff(s).astype(np.float64) * 1e-9
        return ImuWindow(s, d[:, :3], d[:, 3:], float(gaps.max()) if gaps.size else 0.0)

    def mean_accel(self, t0_ns: int, t1_ns: int) -> np.ndarray | None:
        """Mean accelerometer reading (3,) of the samples with stamps in [t0_ns, t1_ns], or None."""
        with self._lock:
            stamps = self._stamps[self._start : self._end]
            i0 = int(np.searchsorted(stamps, t0_ns, side="left"))
            i1 = int(np.searchsorted(stamps, t1_ns, side="right"))
            if i1 <= i0:
                return None
            return self._data[self._start + i0 : self._start + i1, 3:].mean(axis=0)

    def discard_before(self, t_ns: int) -> None:
        """Forget samples no longer needed: keep the last one at/before ``t_ns`` and everything after."""
        with self._lock:
            stamps = self._stamps[self._start : self._end]
            i = int(np.searchsorted(stamps, t_ns, side="right")) - 1
            if i > 0:
                self._start += i
