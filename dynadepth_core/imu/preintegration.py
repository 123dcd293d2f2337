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

from dynadepth_core.geometry.so3 import so3_exp, so3_exp_and_right_jacobian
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


def _check_interval(interval: ImuInterval) -> None:
    gyro, accel = interval.gyro, interval.accel
    if (
        gyro.ndim < 2
        or gyro.shape[-1] != 3
        or accel.shape != gyro.shape
        or interval.stamps_ns.shape != gyro.shape[:-1]
        or interval.mask.shape != gyro.shape[:-1]
    ):
        raise ImuError(
            "ImuInterval shapes must be stamps_ns (..., N), gyro (..., N, 3), accel (..., N, 3), mask (..., N); "
            f"got {tuple(interval.stamps_ns.shape)}, {tuple(gyro.shape)}, {tuple(accel.shape)}, "
            f"{tuple(interval.mask.shape)}"
        )
    if not bool(torch.isfinite(gyro).all() & torch.isfinite(accel).all()):
        raise ImuError("ImuInterval holds NaN/inf gyro or accel samples; drop or repair them first")


def _mv(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Batched matrix-vector product ``(..., 3, 3) x (..., 3) -> (..., 3)``."""
    return (m @ v[..., None])[..., 0]


def _cross_cols(v: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """``skew(v) @ m`` as column-wise cross products (cheaper than a batched 3x3 product).
    ``v (..., 3)``, ``m (..., 3, 3)`` -> ``(..., 3, 3)``."""
    return torch.linalg.cross(v[..., :, None].expand_as(m), m, dim=-2)


def preintegrate_interval(
    interval: ImuInterval,
    bias_gyro: torch.Tensor | None = None,
    bias_accel: torch.Tensor | None = None,
    noise: ImuNoise | None = None,
    scheme: str = "midpoint",
) -> Preintegration:
    """Preintegrate padded intervals, vectorised over the batch and the samples.

    Args:
        interval: stamps_ns (..., N) int64, gyro/accel (..., N, 3), mask (..., N); the first valid
            sample at t0 and the last valid one at t1 (see :func:`slice_interval`).
        bias_gyro, bias_accel: (..., 3) or (3,), rad/s and m/s^2; default zero.
        noise: continuous-time densities for ``cov``; default :class:`ImuNoise` ().
        scheme: ``"midpoint"`` (default) or ``"euler"``.

    Returns:
        :class:`Preintegration` with batch shape ``(...)``; dtype/device follow ``interval.gyro``.

    Only the running rotation product is sequential (N-1 small matrix products). The covariance
    and bias Jacobians use the closed-form transition of the error state in *start-frame*
    coordinates (rotation error ``dtheta = delta_R_k dphi_k``), where step k's transition is
    ``[[I, 0, 0], [-[a_k]^ dt^2/2, I, dt I], [-[a_k]^ dt, 0, I]]`` with ``a_k`` the step's mean
    acceleration rotated into b0 (``[R a]^ R = R [a]^``). Their product from step k+1 to the end is
    ``[[I, 0, 0], [-[d_alpha]^, I, T I], [-[d_beta]^, 0, I]]`` with ``d_beta = beta_N - beta_k+1``,
    ``T = t_N - t_k+1`` and ``d_alpha = alpha_N - alpha_k+1 - beta_k+1 T``, so
    ``cov = sum_k Phi_k B_k Q_k B_k^T Phi_k^T`` and ``J = -sum_k Phi_k B_k`` are one batched
    product each (equal to the step-by-step recursion of Forster Eq. 63/69-70, see docs/MATHS.md).
    """
    if scheme not in SCHEMES:
        raise ImuError(f"unknown preintegration scheme {scheme!r}; use one of {SCHEMES}")
    _check_interval(interval)
    dts_all = interval.dt()
    if bool((dts_all < 0).any()):
        raise ImuError("ImuInterval stamps are not sorted within an interval; sort each interval by stamp")
    noise = ImuNoise() if noise is None else noise
    gyro, accel = interval.gyro, interval.accel
    batch = tuple(gyro.shape[:-2])
    n = gyro.shape[-2]
    dtype, device = gyro.dtype, gyro.device
    bg = _bias(bias_gyro, batch, gyro, "bias_gyro")
    ba = _bias(bias_accel, batch, gyro, "bias_accel")
    eye3 = torch.eye(3, dtype=dtype, device=device)
    if n < 2:  # a single sample: nothing to integrate
        zeros = torch.zeros(*batch, 3, 3, dtype=dtype, device=device)
        zvec = torch.zeros(*batch, 3, dtype=dtype, device=device)
        return Preintegration(
            eye3.expand(*batch, 3, 3), zvec, zvec, torch.zeros(batch, dtype=dtype, device=device),
            torch.zeros(*batch, 9, 9, dtype=dtype, device=device), zeros, zeros, zeros, zeros, zeros, bg, ba,
        )
    dt = dts_all.to(device=device, dtype=dtype)  # (..., K), K = N - 1 steps
    dt_v = dt[..., None]
    dt_m = dt[..., None, None]
    bg_k, ba_k = bg[..., None, :], ba[..., None, :]
    a0 = accel[..., :-1, :] - ba_k  # (..., K, 3)
    a1 = accel[..., 1:, :] - ba_k
    if scheme == "euler":
        w = gyro[..., :-1, :] - bg_k
    else:
        w = 0.5 * (gyro[..., :-1, :] + gyro[..., 1:, :]) - bg_k
    step, jr = so3_exp_and_right_jacobian(w * dt_v)  # (..., K, 3, 3) each

    # The only sequential part: R_k+1 = R_k Exp(w_k dt_k).
    rots = [eye3.expand(*batch, 3, 3)]
    for k in range(n - 1):
        rots.append(rots[-1] @ step[..., k, :, :])
    R_all = torch.stack(rots, -3)  # (..., N, 3, 3)
    R_k, R_k1 = R_all[..., :-1, :, :], R_all[..., 1:, :, :]
    Ra0 = _mv(R_k, a0)
    if scheme == "euler":
        acc = Ra0
    else:
        Ra1 = _mv(R_k1, a1)
        acc = 0.5 * (Ra0 + Ra1)

    # Paper Sec. 3.1 / DESIGN §5: beta_k+1 = beta_k + a dt, alpha_k+1 = alpha_k + beta_k dt + a dt^2/2
    # (pitfall 1: alpha is the double integral, the beta_k dt term included).
    dbeta = acc * dt_v
    beta_nodes = torch.cat((torch.zeros_like(acc[..., :1, :]), torch.cumsum(dbeta, -2)), -2)  # (..., N, 3)
    dalpha = beta_nodes[..., :-1, :] * dt_v + 0.5 * dbeta * dt_v
    alpha_nodes = torch.cat((torch.zeros_like(acc[..., :1, :]), torch.cumsum(dalpha, -2)), -2)
    alpha, beta = alpha_nodes[..., -1, :], beta_nodes[..., -1, :]
    delta_R = R_all[..., -1, :, :]

    # Noise inputs per step in start-frame coordinates, divided by dt (so dt = 0 steps are finite):
    # gyro noise -> rotation R_k+1 J_r dt and (midpoint) velocity v_g through R_k+1 a1;
    # accel noise -> velocity v_a = R_k (euler) or (R_k + R_k+1) / 2 (midpoint); position dt/2 x velocity.
    g_rot = R_k1 @ jr
    euler = scheme == "euler"
    v_a = R_k if euler else 0.5 * (R_k + R_k1)
    # Transition from after step k to the end (closed form above).
    t_rest = (dt.sum(-1, keepdim=True) - torch.cumsum(dt, -1))[..., None]  # (..., K, 1)
    d_beta = beta[..., None, :] - beta_nodes[..., 1:, :]
    d_alpha = alpha[..., None, :] - alpha_nodes[..., 1:, :] - beta_nodes[..., 1:, :] * t_rest
    c = (0.5 * dt_v + t_rest)[..., None]  # (..., K, 1, 1): position gain of a velocity input
    R_N_T = delta_R.transpose(-1, -2)
    m_ag = -_cross_cols(d_alpha, g_rot)
    m_bg = -_cross_cols(d_beta, g_rot)
    if not euler:
        v_g = -0.5 * _cross_cols(Ra1, g_rot) * dt_m
        m_ag = m_ag + c * v_g
        m_bg = m_bg + v_g
    # Bias errors act as constant negative measurement errors (Forster Eq. 69-70): J = -sum_k dt_k M_k.
    jac = torch.zeros(*batch, 9, 6, dtype=dtype, device=device)
    jac[..., 0:3, 0:3] = -(R_N_T @ (g_rot * dt_m).sum(-3))  # rotation rows back to the right tangent
    jac[..., 3:6, 0:3] = -(m_ag * dt_m).sum(-3)
    jac[..., 6:9, 0:3] = -(m_bg * dt_m).sum(-3)
    jac[..., 3:6, 3:6] = -(v_a * (c * dt_m)).sum(-3)
    jac[..., 6:9, 3:6] = -(v_a * dt_m).sum(-3)
    # Discrete noise variance sigma^2 / dt on inputs B = dt M: cov = sum_k dt_k sigma^2 M_k M_k^T
    # (Forster Eq. 63), one product of the (9, 6K) stack [sqrt(dt_k) sigma M_k]_k with its transpose.
    sg = torch.sqrt(dt_m) * noise.gyro_noise
    sa = torch.sqrt(dt_m) * noise.accel_noise
    k = n - 1
    # Gyro inputs reach all 9 rows; accel inputs only position and velocity (rows 3:9).
    flat_g = torch.cat(((R_N_T[..., None, :, :] @ g_rot) * sg, m_ag * sg, m_bg * sg), -2)  # (..., K, 9, 3)
    flat_a = torch.cat((v_a * (c * sa), v_a * sa), -2)  # (..., K, 6, 3)
    flat_g = flat_g.transpose(-3, -2).reshape(*batch, 9, 3 * k)
    flat_a = flat_a.transpose(-3, -2).reshape(*batch, 6, 3 * k)
    cov_a = flat_a @ flat_a.transpose(-1, -2)
    cov = flat_g @ flat_g.transpose(-1, -2) + torch.nn.functional.pad(cov_a, (3, 0, 3, 0))
    jac_g, jac_a = jac[..., 0:3], jac[..., 3:6]
    return Preintegration(
        delta_R=delta_R,
        alpha=alpha,
        beta=beta,
        dt=dt.sum(-1),
        cov=cov,
        dR_dbg=jac_g[..., 0:3, :],
        dalpha_dbg=jac_g[..., 3:6, :],
        dalpha_dba=jac_a[..., 3:6, :],
        dbeta_dbg=jac_g[..., 6:9, :],
        dbeta_dba=jac_a[..., 6:9, :],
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
