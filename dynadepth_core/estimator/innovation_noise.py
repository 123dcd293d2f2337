"""Innovation-matched noise of the pose net's measurement, per axis, learned online (docs/EKF.md).

The pose net's covariance is calibrated once, on the validation bags (``training.calibration``).
How large its errors really are depends on the rig and the scene: on the synthetic default world
its lateral error is ~3 mm per frame, on a randomized rig not seen in training ~26 mm, on the
held-out street family larger still. A fixed covariance is overconfident on one and far too
cautious on the other (fused NEES 37 on a held-out drive, RESULTS.md 2026-12-18).

So the filter matches the measurement covariance to what the drive shows. Per fused frame the
filter's innovation (``FusedStep.innovation``: the pose net's ``[phi, p]`` minus the IMU
prediction's for the same interval, camera axes) is a sensor-only observation of the net's error;
its running mean square per axis, against the running mean of the diagonal of the covariance the
filter would use, gives a factor per axis

    f_i = EWMA(r_i^2) / EWMA(R_ii),     R <- D R D,  D = diag(sqrt(f))

(the covariance-matching form of adaptive Kalman filtering: Mehra 1970; Mohamed and Schwarz 1999
for INS/GNSS). The classic estimate subtracts the prediction's share, ``E[r r^T] - H P H^T``; we do
not: on a car the vehicle model's stated side-slip noise alone exceeds the residuals, so the
difference is mostly negative and says nothing. Without the subtraction the factor is an *upper
bound* on the net's error as long as the prediction's error is independent of the net's (the
residual's variance is then the net's plus the prediction's): the filter never trusts the net more
than its agreement with the IMU shows. (Where the filter's velocity is learned from the same net,
e.g. sideways without the no-side-slip model, the two errors correlate and the bound fails.) Until
``warmup`` residuals are in, the factors are 1 (the calibrated covariance); the mean is a running
mean for the first ``window`` samples and then exponential with weight 1/window; the factors are
clipped to ``bounds``.

The first ``settle`` residuals after each filter (re)start (:meth:`restart`) are not used: the first
update's prediction comes from the start's velocity (the alignment's, or a static start), not from a
converged filter, so its innovation holds the start's error. On one test drive that single
residual was 178 mm sideways against a steady ~3 mm; in an exponential mean of weight 1/10 it still
dominated 40 frames later (RESULTS.md, 2026-12-21).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["InnovationNoise"]


@dataclass
class InnovationNoise:
    """Running per-axis factors on the pose net's measurement covariance (module docstring)."""

    window: float = 10.0
    warmup: int = 10
    bounds: tuple[float, float] = (1e-4, 1e2)
    settle: int = 0
    count: int = 0
    settling: int = 0
    mean_r2: np.ndarray = field(default_factory=lambda: np.zeros(6))
    mean_var: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        if not (np.isfinite(self.window) and self.window >= 1):
            raise ValueError(f"window must be >= 1 frame, got {self.window}")
        if self.warmup < 1:
            raise ValueError(f"warmup must be >= 1 residual, got {self.warmup}")
        if self.settle < 0:
            raise ValueError(f"settle must be >= 0 residuals, got {self.settle}")
        lo, hi = self.bounds
        if not (0 < lo <= 1 <= hi and np.isfinite(hi)):
            raise ValueError(f"bounds must satisfy 0 < low <= 1 <= high, got {self.bounds}")

    def update(self, residual: np.ndarray, var_used: np.ndarray) -> bool:
        """Add one interval: ``residual`` (6,) and the diagonal (6,) of the covariance the filter used
        before this adaptation. Non-finite or non-positive input, and the first ``settle`` residuals
        after :meth:`restart`, are skipped (returns False)."""
        r = np.asarray(residual, dtype=np.float64)
        v = np.asarray(var_used, dtype=np.float64)
        if r.shape != (6,) or v.shape != (6,) or not (np.isfinite(r).all() and np.isfinite(v).all()) \
                or not (v > 0).all():
            return False
        if self.settling > 0:
            self.settling -= 1
            return False
        a = max(1.0 / self.window, 1.0 / (self.count + 1))
        self.mean_r2 = (1 - a) * self.mean_r2 + a * r * r
        self.mean_var = (1 - a) * self.mean_var + a * v
        self.count += 1
        return True

    def factors(self) -> np.ndarray:
        """(6,) variance factors ``[rx, ry, rz, tx, ty, tz]``: ones until ``warmup`` residuals are in."""
        if self.count < self.warmup:
            return np.ones(6)
        return np.clip(self.mean_r2 / self.mean_var, *self.bounds)

    def apply(self, cov: np.ndarray) -> np.ndarray:
        """``D cov D`` with ``D = diag(sqrt(factors))`` (a new array)."""
        d = np.sqrt(self.factors())
        return np.asarray(cov, dtype=np.float64) * np.outer(d, d)

    def restart(self) -> None:
        """The filter (re)started: skip its next ``settle`` residuals (the statistics are kept)."""
        self.settling = self.settle

    def clear(self) -> None:
        """Forget every residual (factors back to 1)."""
        self.count = 0
        self.settling = 0
        self.mean_r2 = np.zeros(6)
        self.mean_var = np.zeros(6)
