"""A simulated IMU for tests: analytic trajectories -> noisy, bias-drifting samples + ground truth.

Everything here is numpy float64 (test fixtures, not a differentiable path). The measurement model
is the paper's (Sec. 3.1) and :mod:`dynadepth_core.conventions`:
``w_m = w_b + b_g + n_g`` and ``a_m = R_bw (a_w + g_w) + b_a + n_a`` with ``g_w`` pointing *up*.
White noise at sample spacing ``dt`` has std ``density / sqrt(dt) = density * sqrt(rate)``; the
biases follow a random walk ``b_i = b_{i-1} + rw * sqrt(dt) * N(0, I)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.imu.errors import ImuError
from dynadepth_core.imu.types import ImuNoise, TrajectoryState

__all__ = [
    "ConstantRateTrajectory",
    "ExactPreintegration",
    "ImuSamples",
    "SinusoidTrajectory",
    "exact_preintegration",
    "imu_from_trajectory",
    "sample_stamps_ns",
]

GRAVITY_W = np.array([0.0, 0.0, GRAVITY_M_S2])


class ImuSamples(NamedTuple):
    """Simulated samples: stamps_ns (M,) int64; gyro, accel, bias_gyro, bias_accel (M, 3) float64."""

    stamps_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    bias_gyro: np.ndarray
    bias_accel: np.ndarray


class ExactPreintegration(NamedTuple):
    """Closed-form preintegrated deltas of a trajectory between two times (numpy float64).

    delta_R = R_wb(t0)^T R_wb(t1); alpha = R_wb(t0)^T (p1 - p0 - v0 dt + g dt^2 / 2);
    beta = R_wb(t0)^T (v1 - v0 + g dt); dt in s.
    """

    delta_R: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    dt: float


def _skew_np(v: np.ndarray) -> np.ndarray:
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack((np.stack((o, -z, y), -1), np.stack((z, o, -x), -1), np.stack((-y, x, o), -1)), -2)


def _exp_np(phi: np.ndarray) -> np.ndarray:
    """Rodrigues on (..., 3) float64, Taylor series below 1e-8 rad^2."""
    t2 = np.sum(phi * phi, -1)
    small = t2 < 1e-8
    t = np.sqrt(np.where(small, 1.0, t2))
    a = np.where(small, 1 - t2 / 6, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24, (1 - np.cos(t)) / (t * t))
    k = _skew_np(phi)
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def _right_jacobian_np(phi: np.ndarray) -> np.ndarray:
    """``J_r(phi) = I - B phi^ + C (phi^)^2`` (Forster et al. 2017, Eq. 8)."""
    t2 = np.sum(phi * phi, -1)
    small = t2 < 1e-8
    t = np.sqrt(np.where(small, 1.0, t2))
    b = np.where(small, 0.5 - t2 / 24, (1 - np.cos(t)) / (t * t))
    c = np.where(small, 1.0 / 6 - t2 / 120, (t - np.sin(t)) / t**3)
    k = _skew_np(phi)
    return np.eye(3) - b[..., None, None] * k + c[..., None, None] * (k @ k)


def _vec3(x: np.ndarray | list[float] | tuple[float, ...] | None, name: str) -> np.ndarray:
    arr = np.zeros(3) if x is None else np.asarray(x, dtype=np.float64)
    if arr.shape != (3,):
        raise ImuError(f"{name} must be a 3-vector, got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class ConstantRateTrajectory:
    """Constant body angular rate and constant world acceleration (both exactly integrable).

    ``R_wb(t) = R_wb0 Exp(omega_b t)``, ``v_w(t) = v_w0 + a_w t``, ``p(t) = p0 + v0 t + a_w t^2/2``.
    omega_b rad/s (in b), a_w m/s^2 without gravity (in w), v_w0 m/s, p_wb0 m, R_wb0 (3, 3).
    """

    omega_b: np.ndarray = field(default_factory=lambda: np.array([0.1, -0.2, 0.3]))
    a_w: np.ndarray = field(default_factory=lambda: np.array([0.5, -0.3, 0.2]))
    v_w0: np.ndarray = field(default_factory=lambda: np.array([5.0, 0.5, -0.1]))
    p_wb0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R_wb0: np.ndarray = field(default_factory=lambda: np.eye(3))

    def state(self, t_s: np.ndarray | float) -> TrajectoryState:
        """Ground truth at times ``t_s`` (N,) float64 seconds."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        omega, a_w = _vec3(self.omega_b, "omega_b"), _vec3(self.a_w, "a_w")
        v0, p0 = _vec3(self.v_w0, "v_w0"), _vec3(self.p_wb0, "p_wb0")
        R_wb = np.asarray(self.R_wb0, dtype=np.float64) @ _exp_np(t[:, None] * omega)
        return TrajectoryState(
            t_s=t,
            R_wb=R_wb,
            p_wb=p0 + v0 * t[:, None] + 0.5 * a_w * t[:, None] ** 2,
            v_w=v0 + a_w * t[:, None],
            a_w=np.broadcast_to(a_w, (t.size, 3)).copy(),
            omega_b=np.broadcast_to(omega, (t.size, 3)).copy(),
        )


@dataclass(frozen=True)
class SinusoidTrajectory:
    """A smooth drive: constant velocity plus sinusoids in position and in the rotation vector.

    ``p(t) = p0 + v0 t + A_p sin(2 pi f_p t + ph_p)`` (per axis) and
    ``R_wb(t) = R_wb0 Exp(theta(t))``, ``theta(t) = A_r sin(2 pi f_r t + ph_r)``; then
    ``omega_b = J_r(theta) theta_dot`` exactly (since ``R^T dR/dt = (J_r(theta) theta_dot)^``).
    Amplitudes in m and rad, frequencies in Hz, phases in rad.
    """

    # Defaults: a car-like drive at 10 m/s with gentle sway, bounce, roll, pitch and yaw.
    v_w0: np.ndarray = field(default_factory=lambda: np.array([10.0, 0.0, 0.0]))
    amp_p: np.ndarray = field(default_factory=lambda: np.array([0.5, 0.3, 0.02]))
    freq_p: np.ndarray = field(default_factory=lambda: np.array([0.2, 0.3, 0.5]))
    phase_p: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 2.0]))
    amp_r: np.ndarray = field(default_factory=lambda: np.array([0.01, 0.02, 0.2]))
    freq_r: np.ndarray = field(default_factory=lambda: np.array([0.8, 0.6, 0.15]))
    phase_r: np.ndarray = field(default_factory=lambda: np.array([0.3, 0.0, 0.5]))
    p_wb0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    R_wb0: np.ndarray = field(default_factory=lambda: np.eye(3))

    def state(self, t_s: np.ndarray | float) -> TrajectoryState:
        """Ground truth at times ``t_s`` (N,) float64 seconds."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))[:, None]
        wp = 2 * np.pi * _vec3(self.freq_p, "freq_p")
        wr = 2 * np.pi * _vec3(self.freq_r, "freq_r")
        amp_p, amp_r = _vec3(self.amp_p, "amp_p"), _vec3(self.amp_r, "amp_r")
        arg_p = wp * t + _vec3(self.phase_p, "phase_p")
        arg_r = wr * t + _vec3(self.phase_r, "phase_r")
        theta = amp_r * np.sin(arg_r)
        theta_dot = amp_r * wr * np.cos(arg_r)
        omega_b = (_right_jacobian_np(theta) @ theta_dot[..., None])[..., 0]
        v0 = _vec3(self.v_w0, "v_w0")
        return TrajectoryState(
            t_s=t[:, 0],
            R_wb=np.asarray(self.R_wb0, dtype=np.float64) @ _exp_np(theta),
            p_wb=_vec3(self.p_wb0, "p_wb0") + v0 * t + amp_p * np.sin(arg_p),
            v_w=v0 + amp_p * wp * np.cos(arg_p),
            a_w=-amp_p * wp**2 * np.sin(arg_p),
            omega_b=omega_b,
        )


def sample_stamps_ns(t0_ns: int, t1_ns: int, rate_hz: float) -> np.ndarray:
    """Regular stamps from ``t0_ns`` while ``<= t1_ns`` at ``rate_hz`` (M,) int64 ns."""
    if rate_hz <= 0:
        raise ImuError(f"rate_hz must be positive, got {rate_hz}")
    step = 1e9 / rate_hz
    n = int(np.floor((t1_ns - t0_ns) / step + 1e-9)) + 1
    return (t0_ns + np.round(np.arange(n) * step)).astype(np.int64)


def imu_from_trajectory(
    state: TrajectoryState,
    noise: ImuNoise | None = None,
    rng: np.random.Generator | None = None,
    bias_gyro0: np.ndarray | None = None,
    bias_accel0: np.ndarray | None = None,
    gravity_w: np.ndarray | None = None,
    stamp_offset_ns: int = 0,
) -> ImuSamples:
    """IMU samples at the times of ``state`` (its ``t_s`` (M,) must be increasing).

    Args:
        state: ground truth at the sample times (e.g. ``traj.state(stamps_ns * 1e-9)``).
        noise: continuous-time densities; None gives noise-free samples and constant biases.
        rng: numpy generator (required when ``noise`` is given, so tests are reproducible).
        bias_gyro0, bias_accel0: initial biases (3,) rad/s and m/s^2, default zero.
        gravity_w: gravity in w pointing up, default ``[0, 0, 9.80665]``.
        stamp_offset_ns: added to ``round(t_s * 1e9)`` to form the stamps.

    Returns:
        :class:`ImuSamples`; ``bias_*`` hold the true bias at every sample.
    """
    t = np.asarray(state.t_s, dtype=np.float64)
    m = t.size
    if m == 0:
        raise ImuError("state has no samples: pass at least one time to traj.state()")
    if m > 1 and np.any(np.diff(t) <= 0):
        raise ImuError("state.t_s must be strictly increasing to simulate an IMU")
    if noise is not None and rng is None:
        raise ImuError("pass rng=np.random.default_rng(seed) when simulating with noise")
    g_w = GRAVITY_W if gravity_w is None else _vec3(gravity_w, "gravity_w")
    bg = np.broadcast_to(_vec3(bias_gyro0, "bias_gyro0"), (m, 3)).copy()
    ba = np.broadcast_to(_vec3(bias_accel0, "bias_accel0"), (m, 3)).copy()
    gyro = state.omega_b.copy()
    # Specific force a_m = R_bw (a_w + g_w) (paper Sec. 3.1).
    accel = np.einsum("nji,nj->ni", state.R_wb, state.a_w + g_w)
    if noise is not None and rng is not None:
        dt = np.diff(t, prepend=t[0] - (t[1] - t[0]) if m > 1 else t[0] - 0.01)
        # Random walk: the bias change over dt has std rw * sqrt(dt).
        steps_g = rng.standard_normal((m, 3)) * (noise.gyro_bias_rw * np.sqrt(dt))[:, None]
        steps_a = rng.standard_normal((m, 3)) * (noise.accel_bias_rw * np.sqrt(dt))[:, None]
        steps_g[0] = 0.0
        steps_a[0] = 0.0
        bg = bg + np.cumsum(steps_g, 0)
        ba = ba + np.cumsum(steps_a, 0)
        gyro = gyro + rng.standard_normal((m, 3)) * (noise.gyro_noise / np.sqrt(dt))[:, None]
        accel = accel + rng.standard_normal((m, 3)) * (noise.accel_noise / np.sqrt(dt))[:, None]
    stamps = (np.round(t * 1e9).astype(np.int64) + np.int64(stamp_offset_ns)).astype(np.int64)
    return ImuSamples(stamps, gyro + bg, accel + ba, bg, ba)


def exact_preintegration(
    traj: ConstantRateTrajectory | SinusoidTrajectory,
    t0_s: float,
    t1_s: float,
    gravity_w: np.ndarray | None = None,
) -> ExactPreintegration:
    """Closed-form (ΔR, α, β) between ``t0_s`` and ``t1_s`` from the trajectory's ground truth.

    Inverts ``p1 = p0 + v0 dt - g dt^2/2 + R0 alpha`` and ``v1 = v0 - g dt + R0 beta`` (paper Sec. 3.1).
    """
    g_w = GRAVITY_W if gravity_w is None else _vec3(gravity_w, "gravity_w")
    s = traj.state(np.array([t0_s, t1_s]))
    dt = float(t1_s - t0_s)
    R0_T = s.R_wb[0].T
    return ExactPreintegration(
        delta_R=R0_T @ s.R_wb[1],
        alpha=R0_T @ (s.p_wb[1] - s.p_wb[0] - s.v_w[0] * dt + 0.5 * g_w * dt * dt),
        beta=R0_T @ (s.v_w[1] - s.v_w[0] + g_w * dt),
        dt=dt,
    )
