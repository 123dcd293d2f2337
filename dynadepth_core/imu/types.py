"""Plain records shared by the IMU, EKF, data and estimator modules.

Units: stamps int64 ns (sensor clock), gyro rad/s, accel m/s^2 specific force, both in the IMU
body frame ``b``. Noise densities are continuous-time (per sqrt(Hz)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU noise densities (one value per axis, same on all axes).

    gyro_noise: rad/s/sqrt(Hz); accel_noise: m/s^2/sqrt(Hz);
    gyro_bias_rw: rad/s^2/sqrt(Hz); accel_bias_rw: m/s^3/sqrt(Hz).
    A discrete white-noise sample at rate f has std ``density * sqrt(f)``.
    """

    gyro_noise: float = 1.7e-4
    accel_noise: float = 2.0e-3
    gyro_bias_rw: float = 2.0e-6
    accel_bias_rw: float = 3.0e-4


@dataclass
class ImuInterval:
    """The IMU samples of one (or B) frame intervals [t0, t1], padded to N samples.

    The first valid sample is at ``t0`` and the last valid one at ``t1`` (interpolated from the
    stream); samples in between are the measured ones. Padding sits at the end with ``mask`` False
    and repeats the last valid sample, so integrating it adds nothing (dt = 0).

    stamps_ns (B, N) int64; gyro (B, N, 3); accel (B, N, 3); mask (B, N) bool.
    """

    stamps_ns: torch.Tensor
    gyro: torch.Tensor
    accel: torch.Tensor
    mask: torch.Tensor

    def dt(self) -> torch.Tensor:
        """Sample spacing in float64 seconds, (B, N-1), 0 across padding."""
        d = (self.stamps_ns[..., 1:] - self.stamps_ns[..., :-1]).to(torch.float64) * 1e-9
        return d * self.mask[..., 1:].to(d.dtype)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> ImuInterval:
        """Move gyro/accel to ``device``/``dtype`` (stamps stay int64, mask bool)."""
        return ImuInterval(
            self.stamps_ns.to(device),
            self.gyro.to(device=device, dtype=dtype),
            self.accel.to(device=device, dtype=dtype),
            self.mask.to(device),
        )


@dataclass
class TrajectoryState:
    """Ground-truth kinematics of the IMU body at times ``t_s`` (float64 seconds), numpy, (N, ...).

    R_wb (N, 3, 3) body-to-world rotation; p_wb (N, 3) body position in w [m]; v_w (N, 3) body
    velocity in w [m/s]; a_w (N, 3) body acceleration in w without gravity [m/s^2]; omega_b (N, 3)
    body angular rate in b [rad/s].
    """

    t_s: np.ndarray
    R_wb: np.ndarray
    p_wb: np.ndarray
    v_w: np.ndarray
    a_w: np.ndarray
    omega_b: np.ndarray
