"""A simulated GNSS velocity receiver for synthetic drives (the paper's speed sensor, issue #18).

DynaDepth (ECCV 2022, Sec. 3.3) ties the norm of the predicted velocity to a GNSS *speed*. A real
receiver reports a velocity vector in a local level frame (u-blox ``NAV-VELNED``, KITTI OXTS
``vn/ve/vu``) with per-axis errors of a few cm/s that are partly white and partly slowly varying
(multipath, atmosphere). The error model here, per ENU axis and independent between axes:

    v_meas(t_i) = v_true(t_i) + b(t_i) + w_i,      w_i ~ N(0, sigma_white^2)
    b(t_i) = exp(-dt / tau) b(t_i-1) + N(0, sigma_bias^2 (1 - exp(-2 dt / tau)))   (Gauss-Markov,
                                                                               b(0) ~ N(0, sigma_bias^2))

Defaults: sigma_white 0.05 m/s, sigma_bias 0.03 m/s, tau 60 s, 10 Hz, stamps offset by 37 ms from
the camera's (a receiver has its own clock: readers must interpolate). The message covariance is
``sigma_white^2 + sigma_bias^2`` per axis (the stationary variance of the whole error). The antenna
sits at the IMU origin (no lever arm). The synthetic street frame (x along the street, y left,
z up) is taken as the ENU frame (x = east, y = north, z = up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynadepth_core.data.synthetic.errors import SynthError


@dataclass(frozen=True)
class GnssModel:
    """GNSS velocity error model (module docstring). All in SI units."""

    rate_hz: float = 10.0
    sigma_white_mps: float = 0.05
    sigma_bias_mps: float = 0.03
    bias_tau_s: float = 60.0
    stamp_offset_s: float = 0.037

    def validate(self) -> None:
        """Raise :class:`SynthError` naming the first bad value."""
        if not 0.5 <= self.rate_hz <= 100.0:
            raise SynthError(f"--gnss-rate {self.rate_hz}: use 0.5..100 Hz (0 disables: --no-gnss)")
        if self.sigma_white_mps <= 0 or self.sigma_bias_mps < 0 or self.bias_tau_s <= 0:
            raise SynthError(
                f"GNSS noise must be positive (white {self.sigma_white_mps}, bias {self.sigma_bias_mps} m/s, "
                f"tau {self.bias_tau_s} s)"
            )

    @property
    def variance(self) -> float:
        """Per-axis variance written into the message covariance [(m/s)^2]."""
        return self.sigma_white_mps**2 + self.sigma_bias_mps**2


def gnss_times(model: GnssModel, t_start_s: float, t_end_s: float) -> np.ndarray:
    """Receiver epochs (G,) in drive seconds within [t_start_s, t_end_s], offset by ``stamp_offset_s``."""
    period = 1.0 / model.rate_hz
    first = np.ceil((t_start_s - model.stamp_offset_s) / period)
    last = np.floor((t_end_s - model.stamp_offset_s) / period)
    return np.arange(first, last + 1) * period + model.stamp_offset_s


def simulate_gnss_velocity(
    v_true_enu: np.ndarray, t_s: np.ndarray, model: GnssModel, rng: np.random.Generator
) -> np.ndarray:
    """Measured velocities (G, 3) [m/s] from the true ones (G, 3) at epochs ``t_s`` (G,) [s]."""
    v = np.asarray(v_true_enu, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] != np.asarray(t_s).shape[0]:
        raise SynthError(f"v_true_enu must be (G, 3) matching t_s (G,), got {v.shape} and {np.shape(t_s)}")
    n = v.shape[0]
    bias = np.zeros((n, 3))
    b = rng.normal(0.0, model.sigma_bias_mps, 3)
    dts = np.diff(np.asarray(t_s, dtype=np.float64), prepend=float(t_s[0]) if n else 0.0)
    for i in range(n):
        phi = np.exp(-dts[i] / model.bias_tau_s)
        b = phi * b + rng.normal(0.0, model.sigma_bias_mps * np.sqrt(max(1.0 - phi * phi, 0.0)), 3)
        bias[i] = b
    return v + bias + rng.normal(0.0, model.sigma_white_mps, (n, 3))
