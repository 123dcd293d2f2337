"""Configuration of the camera-centric EKF: initial covariance and numerical safety knobs.

The defaults of the initial covariance are the constants of the original DynaDepth implementation
(DESIGN.md section 5): zero for the relative rotation/position (the filter starts exactly at the
extrinsics ``T_cb``), 1e-4 (m/s)^2 for velocity, 1e-8 (m/s^2)^2 for gravity, 1e-12 (rad/s)^2 for the
gyro bias and 1e-2 (m/s^2)^2 for the accelerometer bias (per axis). They are parameters because they
decide how much the filter trusts the IMU prior against the pose network, and so the gain
(pitfall 5 of DESIGN.md section 6; see docs/EKF.md for measured gains).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dynadepth_core.ekf.errors import EkfError
from dynadepth_core.imu.types import ImuNoise

__all__ = ["ORIGINAL_NOISE", "STATE_DIM", "EkfConfig", "initial_covariance", "noise_diagonal", "noise_diagonal_np"]

STATE_DIM = 18
"""Error state ``[dphi, dp, dv, dg, db_g, db_a]`` (DESIGN.md section 5, paper Sec. 3.2)."""

QD_RULES = ("midpoint", "paper")

SL_PHI, SL_P, SL_V, SL_G, SL_BG, SL_BA = (slice(3 * i, 3 * i + 3) for i in range(6))

ORIGINAL_NOISE = ImuNoise(
    gyro_noise=1e-7**0.5,
    accel_noise=1e-2**0.5,
    gyro_bias_rw=1e-7**0.5,
    accel_bias_rw=1e-3**0.5,
)
"""Continuous noise densities equal to the original implementation's variances (gyro 1e-7,
accel 1e-2, gyro-bias 1e-7, accel-bias 1e-3 per axis), as an :class:`ImuNoise` (densities are the
square roots)."""


@dataclass(frozen=True)
class EkfConfig:
    """Initial error-state variances (per axis) and numerical settings.

    var_rot [rad^2], var_pos [m^2]: relative pose at t_k; zero because c_k is the reference frame.
    var_vel [(m/s)^2], var_grav [(m/s^2)^2]: uncertainty of the given ``v_ck``/``g_ck``.
    var_bias_gyro [(rad/s)^2], var_bias_accel [(m/s^2)^2]: uncertainty of the nominal biases.
    jitter: relative diagonal added to the *normalised* innovation covariance before the Cholesky
    factorisation (scale-free, so huge and tiny covariances factor alike); ``None`` picks 1e-10 for
    float64 and 1e-6 for float32.
    check_finite: raise :class:`EkfError` on NaN/inf inputs (one device sync per call).
    qd_rule: quadrature of the discrete noise ``Q_d = int Phi(s) G Q_c G^T Phi(s)^T ds`` per IMU
        step: ``"midpoint"`` (Phi at dt/2, default; matches the preintegration covariance) or
        ``"paper"`` (Phi at dt, the paper's ``Phi G Q G^T Phi^T dt``, which overstates the
        accelerometer part of the position variance by ~15% over 10 steps).
    """

    var_rot: float = 0.0
    var_pos: float = 0.0
    var_vel: float = 1e-4
    var_grav: float = 1e-8
    var_bias_gyro: float = 1e-12
    var_bias_accel: float = 1e-2
    jitter: float | None = None
    check_finite: bool = True
    qd_rule: str = "midpoint"

    def __post_init__(self) -> None:
        for name in ("var_rot", "var_pos", "var_vel", "var_grav", "var_bias_gyro", "var_bias_accel"):
            value = getattr(self, name)
            if not (value >= 0.0 and value < float("inf")):
                raise EkfError(f"EkfConfig.{name} must be a finite variance >= 0, got {value}")
        if self.jitter is not None and not (0.0 <= self.jitter < 1.0):
            raise EkfError(f"EkfConfig.jitter must be in [0, 1) (relative), got {self.jitter}")
        if self.qd_rule not in QD_RULES:
            raise EkfError(f"EkfConfig.qd_rule must be one of {QD_RULES}, got {self.qd_rule!r}")

    def jitter_for(self, dtype: torch.dtype) -> float:
        """The Cholesky jitter used for ``dtype``."""
        if self.jitter is not None:
            return self.jitter
        return 1e-10 if dtype == torch.float64 else 1e-6


def initial_covariance(
    config: EkfConfig, batch: int, dtype: torch.dtype, device: torch.device | None = None
) -> torch.Tensor:
    """Diagonal initial error-state covariance ``P0 (batch, 18, 18)`` from ``config``."""
    diag = torch.tensor(
        [config.var_rot, config.var_pos, config.var_vel, config.var_grav, config.var_bias_gyro, config.var_bias_accel],
        dtype=dtype,
        device=device,
    ).repeat_interleave(3)
    return torch.diag_embed(diag).expand(batch, STATE_DIM, STATE_DIM).clone()


def noise_diagonal(noise: ImuNoise, dtype: torch.dtype, device: torch.device | None = None) -> torch.Tensor:
    """``diag(G Q_c G^T)`` (18,) for the paper's G and ``Q_c = D(s_g^2, s_bg^2, s_a^2, s_ba^2)``.

    With G as in the paper (Sec. 3.2) the product is diagonal and independent of the rotation:
    the accelerometer block is ``R s_a^2 I R^T = s_a^2 I``. Units: densities squared, i.e. per second.
    """
    return torch.tensor(_noise_per_block(noise), dtype=dtype, device=device).repeat_interleave(3)


def _noise_per_block(noise: ImuNoise) -> list[float]:
    for name in ("gyro_noise", "accel_noise", "gyro_bias_rw", "accel_bias_rw"):
        value = getattr(noise, name)
        if not (value >= 0.0 and value < float("inf")):
            raise EkfError(f"ImuNoise.{name} must be a finite density >= 0, got {value}")
    return [noise.gyro_noise**2, 0.0, noise.accel_noise**2, 0.0, noise.gyro_bias_rw**2, noise.accel_bias_rw**2]


def noise_diagonal_np(noise: ImuNoise) -> np.ndarray:
    """:func:`noise_diagonal` as a float64 numpy array (the node's back end)."""
    return np.repeat(_noise_per_block(noise), 3)
