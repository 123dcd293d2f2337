"""Batched, differentiable IMU preintegration with covariance and first-order bias Jacobians.

Preintegrated terms between frame times t0 and t1 (paper Sec. 3.2.1; Forster et al., "On-Manifold
Preintegration for Real-Time Visual-Inertial Odometry", TRO 2017, Sec. V-VI):
``delta_R = R_{b0 b1}``, ``alpha = ∫∫ R_{b0 bt} a_t dt^2`` (position delta) and
``beta = ∫ R_{b0 bt} a_t dt`` (velocity delta), with the biases removed from the samples.

Schemes (per step i over dt_i = t_i - t_{i-1}, DESIGN.md §5):
- ``midpoint``: w = (w_{i-1} + w_i)/2 - b_g; R_i = R_{i-1} Exp(w dt);
  a = (R_{i-1}(a_{i-1} - b_a) + R_i (a_i - b_a))/2; alpha += beta dt + a dt^2/2; beta += a dt.
- ``euler``: piecewise-constant samples (held from t_{i-1}), the scheme GTSAM approximates.

Linearised error propagation (right perturbation ``delta_R_true = delta_R Exp(dphi)``, state
``e = [dphi, dalpha, dbeta]``): ``e_i = A e_{i-1} + B_w n_w + B_a n_a`` with
``A = [[E^T, 0, 0], [dt^2/2 M_phi, I, dt I], [dt M_phi, 0, I]]``, ``E = Exp(w dt)``, and
``M_phi = d a / d phi``; the continuous noise densities become discrete variances ``sigma^2 / dt``
(Forster Eq. 62-63). The bias Jacobians obey ``J_i = A J_{i-1} - B`` (Forster Eq. 69-70 and App. B):
a bias error enters exactly as a constant negative measurement error.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dynadepth_core.geometry.so3 import right_jacobian, skew, so3_exp
from dynadepth_core.imu.errors import ImuError
from dynadepth_core.imu.interval import ArrayLike, as_stream, slice_interval, stack_intervals
from dynadepth_core.imu.types import ImuInterval, ImuNoise

__all__ = ["SCHEMES", "Preintegration", "preintegrate", "preintegrate_interval"]

SCHEMES = ("midpoint", "euler")


@dataclass
class Preintegration:
    """Result of :func:`preintegrate` / :func:`preintegrate_interval`; ``(...)`` = batch shape.

    delta_R (..., 3, 3) = R_{b0 b1}; alpha (..., 3) position delta [m]; beta (..., 3) velocity delta
    [m/s]; dt (...) interval length [s]; cov (..., 9, 9) of [dphi, dalpha, dbeta] (rotation error
    on the right, ``delta_R Exp(dphi)``); dR_dbg ... dbeta_dba (..., 3, 3) first-order Jacobians
    w.r.t. the biases (dR_dbg is the right-tangent Jacobian: ``delta_R(b + db) ~= delta_R
    Exp(dR_dbg db_g)``); bias_gyro, bias_accel (..., 3) the biases the deltas were computed with.
    """

    delta_R: torch.Tensor
    alpha: torch.Tensor
    beta: torch.Tensor
    dt: torch.Tensor
    cov: torch.Tensor
    dR_dbg: torch.Tensor
    dalpha_dbg: torch.Tensor
    dalpha_dba: torch.Tensor
    dbeta_dbg: torch.Tensor
    dbeta_dba: torch.Tensor
    bias_gyro: torch.Tensor
    bias_accel: torch.Tensor

    def corrected(
        self, bias_gyro: torch.Tensor | None = None, bias_accel: torch.Tensor | None = None
    ) -> Preintegration:
        """Deltas for new biases (..., 3) to first order, without re-integration (Forster Eq. 44).

        Covariance and Jacobians are kept; the returned object records the new biases.
        """
        bg = self.bias_gyro if bias_gyro is None else bias_gyro.to(self.alpha)
        ba = self.bias_accel if bias_accel is None else bias_accel.to(self.alpha)
        dbg = (bg - self.bias_gyro)[..., None]
        dba = (ba - self.bias_accel)[..., None]
        delta_R = self.delta_R @ so3_exp((self.dR_dbg @ dbg)[..., 0])
        alpha = self.alpha + (self.dalpha_dbg @ dbg + self.dalpha_dba @ dba)[..., 0]
        beta = self.beta + (self.dbeta_dbg @ dbg + self.dbeta_dba @ dba)[..., 0]
        return Preintegration(
            delta_R, alpha, beta, self.dt, self.cov, self.dR_dbg, self.dalpha_dbg, self.dalpha_dba,
            self.dbeta_dbg, self.dbeta_dba, bg.expand_as(self.alpha), ba.expand_as(self.alpha),
        )


def _bias(b: torch.Tensor | None, batch: tuple[int, ...], like: torch.Tensor, name: str) -> torch.Tensor:
    if b is None:
        return torch.zeros(*batch, 3, dtype=like.dtype, device=like.device)
    b = torch.as_tensor(b, device=like.device).to(like.dtype)
    if b.shape[-1:] != (3,):
        raise ImuError(f"{name} must have shape (..., 3) matching the batch {batch}, got {tuple(b.shape)}")
    try:
        return b.expand(*batch, 3)
    except RuntimeError as err:
        raise ImuError(f"{name} of shape {tuple(b.shape)} does not broadcast to the batch {batch}") from err


def preintegrate_interval(
    interval: ImuInterval,
    bias_gyro: torch.Tensor | None = None,
    bias_accel: torch.Tensor | None = None,
    noise: ImuNoise | None = None,
    scheme: str = "midpoint",
) -> Preintegration:
    """Preintegrate padded intervals, vectorised over the batch (loop over the N samples only).

    Args:
        interval: stamps_ns (..., N) int64, gyro/accel (..., N, 3), mask (..., N); the first valid
            sample at t0 and the last valid one at t1 (see :func:`slice_interval`).
        bias_gyro, bias_accel: (..., 3) or (3,), rad/s and m/s^2; default zero.
        noise: continuous-time densities for ``cov``; default :class:`ImuNoise` ().
        scheme: ``"midpoint"`` (default) or ``"euler"``.

    Returns:
        :class:`Preintegration` with batch shape ``(...)``; dtype/device follow ``interval.gyro``.
    """
    if scheme not in SCHEMES:
        raise ImuError(f"unknown preintegration scheme {scheme!r}; use one of {SCHEMES}")
    gyro, accel = interval.gyro, interval.accel
    if gyro.ndim < 2 or gyro.shape[-1] != 3 or accel.shape != gyro.shape or interval.stamps_ns.shape != gyro.shape[:-1]:
        raise ImuError(
            "ImuInterval shapes must be stamps_ns (..., N), gyro (..., N, 3), accel (..., N, 3); got "
            f"{tuple(interval.stamps_ns.shape)}, {tuple(gyro.shape)}, {tuple(accel.shape)}"
        )
    if not bool(torch.isfinite(gyro).all() & torch.isfinite(accel).all()):
        raise ImuError("ImuInterval holds NaN/inf gyro or accel samples; drop or repair them first")
    dts_all = interval.dt()
    if bool((dts_all < 0).any()):
        raise ImuError("ImuInterval stamps are not sorted within an interval; sort each interval by stamp")
    noise = ImuNoise() if noise is None else noise
    batch = tuple(gyro.shape[:-2])
    n = gyro.shape[-2]
    dtype, device = gyro.dtype, gyro.device
    bg = _bias(bias_gyro, batch, gyro, "bias_gyro")
    ba = _bias(bias_accel, batch, gyro, "bias_accel")
    dts = dts_all.to(device=device, dtype=dtype)

    eye3 = torch.eye(3, dtype=dtype, device=device).expand(*batch, 3, 3)
    zeros3 = torch.zeros_like(eye3)
    delta_R = eye3
    alpha = torch.zeros(*batch, 3, dtype=dtype, device=device)
    beta = torch.zeros_like(alpha)
    cov = torch.zeros(*batch, 9, 9, dtype=dtype, device=device)
    jac = torch.zeros(*batch, 9, 6, dtype=dtype, device=device)  # d[phi, alpha, beta] / d[b_g, b_a]
    var_g, var_a = noise.gyro_noise**2, noise.accel_noise**2
    euler = scheme == "euler"

    for i in range(1, n):
        dt = dts[..., i - 1, None]  # (..., 1)
        dt_m = dt[..., None]  # (..., 1, 1)
        a0 = accel[..., i - 1, :] - ba
        if euler:
            w = gyro[..., i - 1, :] - bg
        else:
            w = 0.5 * (gyro[..., i - 1, :] + gyro[..., i, :]) - bg
        step = so3_exp(w * dt)
        jr = right_jacobian(w * dt)
        R_next = delta_R @ step
        Ra0 = (delta_R @ a0[..., None])[..., 0]
        if euler:
            acc = Ra0
            m_phi = -delta_R @ skew(a0)
            m_w = zeros3
            m_a = delta_R
        else:
            a1 = accel[..., i, :] - ba
            acc = 0.5 * (Ra0 + (R_next @ a1[..., None])[..., 0])
            r1_a1x = R_next @ skew(a1)
            # d acc / d phi (through R_{i-1} and R_i = R_{i-1} E): -(R a0^ + R_i a1^ E^T) / 2
            m_phi = -0.5 * (delta_R @ skew(a0) + r1_a1x @ step.transpose(-1, -2))
            # d acc / d w (through R_i's right perturbation J_r dt)
            m_w = -0.5 * r1_a1x @ jr * dt_m
            m_a = 0.5 * (delta_R + R_next)
        # Paper Sec. 3.1 / DESIGN §5: alpha uses the previous beta and the step's mean acceleration
        # (pitfall 1: the original code dropped the beta*dt term).
        alpha = alpha + beta * dt + 0.5 * acc * dt * dt
        beta = beta + acc * dt

        half_dt2 = 0.5 * dt_m * dt_m
        row_phi = torch.cat((step.transpose(-1, -2), zeros3, zeros3), -1)
        row_alpha = torch.cat((half_dt2 * m_phi, eye3, dt_m * eye3), -1)
        row_beta = torch.cat((dt_m * m_phi, zeros3, eye3), -1)
        A = torch.cat((row_phi, row_alpha, row_beta), -2)
        # Noise input matrices divided by dt (so dt = 0 steps stay finite): B = dt * B_over_dt.
        b_w = torch.cat((jr, 0.5 * dt_m * m_w, m_w), -2)
        b_a = torch.cat((zeros3, 0.5 * dt_m * m_a, m_a), -2)
        cov = A @ cov @ A.transpose(-1, -2) + dt_m * (
            var_g * b_w @ b_w.transpose(-1, -2) + var_a * b_a @ b_a.transpose(-1, -2)
        )
        jac = A @ jac - dt_m * torch.cat((b_w, b_a), -1)
        delta_R = R_next

    total_dt = dts.sum(-1) if n > 1 else torch.zeros(batch, dtype=dtype, device=device)
    return Preintegration(
        delta_R=delta_R,
        alpha=alpha,
        beta=beta,
        dt=total_dt,
        cov=0.5 * (cov + cov.transpose(-1, -2)),
        dR_dbg=jac[..., 0:3, 0:3],
        dalpha_dbg=jac[..., 3:6, 0:3],
        dalpha_dba=jac[..., 3:6, 3:6],
        dbeta_dbg=jac[..., 6:9, 0:3],
        dbeta_dba=jac[..., 6:9, 3:6],
        bias_gyro=bg,
        bias_accel=ba,
    )


def preintegrate(
    stamps_ns: ArrayLike,
    gyro: ArrayLike,
    accel: ArrayLike,
    t0_ns: int | ArrayLike,
    t1_ns: int | ArrayLike,
    bias_gyro: torch.Tensor | None = None,
    bias_accel: torch.Tensor | None = None,
    noise: ImuNoise | None = None,
    scheme: str = "midpoint",
) -> Preintegration:
    """Preintegrate one IMU stream over ``[t0_ns, t1_ns]`` (or B intervals given (B,) ends).

    Args:
        stamps_ns: (M,) int64 ns, non-decreasing; samples may start before t0 and end after t1.
        gyro: (M, 3) rad/s; accel: (M, 3) m/s^2 specific force, in the IMU frame (torch or numpy).
        t0_ns, t1_ns: int ns, or (B,) for B intervals of the same stream.
        bias_gyro, bias_accel: (3,) or (B, 3); default zero.
        noise: :class:`ImuNoise` densities for ``cov`` (default ``ImuNoise()``).
        scheme: ``"midpoint"`` or ``"euler"``.

    Returns:
        :class:`Preintegration`, unbatched for scalar ends, batch (B,) otherwise. Values at t0/t1 are
        interpolated linearly from the stream. Raises :class:`ImuError` on unsorted stamps, NaN, or
        an interval the stream does not cover.
    """
    s, g, a = as_stream(stamps_ns, gyro, accel)
    t0 = torch.as_tensor(t0_ns).reshape(-1)
    t1 = torch.as_tensor(t1_ns).reshape(-1)
    if t0.shape != t1.shape:
        raise ImuError(f"t0_ns and t1_ns must have the same number of intervals, got {t0.numel()} and {t1.numel()}")
    scalar = torch.as_tensor(t0_ns).ndim == 0
    parts = [slice_interval(s, g, a, int(lo), int(hi)) for lo, hi in zip(t0.tolist(), t1.tolist())]
    interval = stack_intervals(parts)
    if scalar:
        interval = ImuInterval(interval.stamps_ns[0], interval.gyro[0], interval.accel[0], interval.mask[0])
    return preintegrate_interval(interval, bias_gyro, bias_accel, noise, scheme)
