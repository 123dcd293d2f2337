"""The yaw between base_link's x axis and a wheeled vehicle's direction of travel, learned online.

The no-side-slip constraint (``EstimatorConfig.nonholonomic_std``) tells the filter that base_link moves
along its own x axis. A real car does not quite: KITTI 2011_09_26_drive_0001's OXTS moves a steady 0.43°
off its own axes plus ~0.28° RMS of slow slip (docs/RESULTS.md, eighth session), and a camera rig's
``T_base_imu`` calibration carries a mounting yaw of the same size. Until now the published covariances
only *considered* a 0.5° yaw (``nonholonomic_yaw_std``): the estimate kept the constraint's direction,
and on a car that never slips (the simulator's) the sideways axis was under-confident (all intervals within
1 sigma).

With the tracks' translation (``visual_translation: tracks``: geometry, not the pose net, which reads
-0.02 to -0.08° on every drive whether the car slips or not; ninth session) the direction of travel is
measured every frame: base_link's chord over the interval, turned back by half the interval's (gyro)
rotation, is ``(cos psi, sin psi)`` times the step. This module is a scalar Kalman filter on that angle:
prior ``N(0, nonholonomic_yaw_std^2)`` (the yaw a real mounting has), a random walk of
``nonholonomic_yaw_walk`` rad/sqrt(s) for the slip that varies over seconds, one update per tracked frame
with the tracks' own sideways variance, and a 3-sigma gate (a frame whose tracks point elsewhere, e.g.
under occluders, does not steer it). The estimator turns the constraint by the estimate and considers
only its remaining standard deviation (``Estimator._yaw_std``).

This is the direction-of-travel analogue of online extrinsic calibration in VIO (OpenVINS estimates the
camera-IMU extrinsics in its state; Li & Mourikis, "High-precision, consistent EKF-based visual-inertial
odometry", IJRR 2013); kept outside the EKF's state because it is one slowly varying angle that the
filter's own states do not observe (the constraint would otherwise confirm itself).

Conventions: ``psi`` > 0 is travel to the left of base_link's x axis (REP 103: x forward, y left, z up);
the constraint then applies in the frame ``Rz(-psi)`` of base_link (:meth:`MountYaw.travel_rotation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MountYaw", "MountYawSnapshot"]

GATE_CHI2_1DOF = 9.0
"""A measurement farther than 3 sigma (innovation + measurement) from the estimate is not used."""


@dataclass(frozen=True)
class MountYawSnapshot:
    """The estimate [rad], its 1-sigma [rad], measurements used and gated out."""

    yaw: float
    std: float
    updates: int
    rejected: int


class MountYaw:
    """Scalar Kalman filter on the direction of travel's yaw in base_link (module docstring).

    prior_std: [rad] 1-sigma of the yaw before any measurement (> 0); walk: [rad/sqrt(s)] its random walk;
    min_speed: [m/s] slower intervals are not used (the direction of a near-standstill is noise).
    """

    def __init__(self, prior_std: float, walk: float = 0.0, min_speed: float = 1.0) -> None:
        if not (math.isfinite(prior_std) and prior_std > 0):
            raise ValueError(f"MountYaw prior_std must be > 0 rad, got {prior_std}")
        if not (math.isfinite(walk) and walk >= 0):
            raise ValueError(f"MountYaw walk must be >= 0 rad/sqrt(s), got {walk}")
        self.prior_std, self.walk, self.min_speed = float(prior_std), float(walk), float(min_speed)
        self.yaw = 0.0
        self.var = self.prior_std**2
        self.updates = 0
        self.rejected = 0

    @property
    def std(self) -> float:
        """The estimate's 1-sigma [rad]."""
        return math.sqrt(self.var)

    def snapshot(self) -> MountYawSnapshot:
        return MountYawSnapshot(self.yaw, self.std, self.updates, self.rejected)

    def travel_rotation(self) -> np.ndarray:
        """(3, 3) ``Rz(-yaw)``: base_link vectors into the frame whose x axis is the direction of travel."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])

    def predict(self, dt_s: float) -> None:
        """The random walk over ``dt_s`` seconds (the variance grows by ``walk^2 dt``)."""
        if dt_s > 0 and math.isfinite(dt_s):
            self.var += self.walk * self.walk * dt_s

    def measure(self, t_base: np.ndarray, cov_t_base: np.ndarray, yaw_turn: float, dt_s: float) -> bool:
        """One interval's base_link translation ``t_base`` (3,) in the interval's first base_link axes, its
        covariance (3, 3), the base's yaw over the interval ``yaw_turn`` [rad] (the gyro's) and the interval
        ``dt_s``. Returns whether it updated the estimate (False: too slow, reversing, non-finite, gated)."""
        t = np.asarray(t_base, dtype=np.float64)
        cov = np.asarray(cov_t_base, dtype=np.float64)
        if not (np.isfinite(t).all() and np.isfinite(cov).all() and math.isfinite(yaw_turn) and dt_s > 0):
            return False
        # the chord of a constant-curvature arc points half the turn ahead of the start's x axis
        c, s = math.cos(0.5 * yaw_turn), math.sin(0.5 * yaw_turn)
        x = c * t[0] + s * t[1]
        y = -s * t[0] + c * t[1]
        if x < self.min_speed * dt_s:
            return False
        d = np.array([-s, c])
        var_y = float(d @ cov[:2, :2] @ d)
        if not (var_y > 0 and math.isfinite(var_y)):
            return False
        psi = math.atan2(y, x)
        r = var_y / (x * x)
        nu = psi - self.yaw
        S = self.var + r
        if nu * nu > GATE_CHI2_1DOF * S:
            self.rejected += 1
            return False
        k = self.var / S
        self.yaw += k * nu
        self.var *= 1.0 - k
        self.updates += 1
        return True
