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

from dynadepth_core.geometry.so3 import so3_exp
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


# Structure-of-arrays layout: a vector is (3, C, K), a matrix (3, 3, C, K) [row, col, interval, step],
# so every operation below is one elementwise pass over long contiguous rows (C*K values) instead of
# a batched product of tiny 3x3 matrices; C intervals are processed per chunk to keep the
# temporaries in the L2 cache.
_P1 = [1, 2, 0]  # cross(u, v)_r = u_P1[r] v_P2[r] - u_P2[r] v_P1[r]
_P2 = [2, 0, 1]
_SKEW_IDX = torch.tensor([[0, 2, 1], [2, 1, 0], [1, 0, 2]])
_SKEW_SIGN = ((0.0, -1.0, 1.0), (1.0, 0.0, -1.0), (-1.0, 1.0, 0.0))


def _soa_mm(m1: torch.Tensor, m2: torch.Tensor) -> torch.Tensor:
    """``m1 @ m2`` for SoA matrices ``(3, 3, ...)`` (a broadcast product summed over the inner index)."""
    return (m1[:, :, None] * m2[None]).sum(1)


def _soa_exp_and_jr(phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``Exp(phi)`` and ``J_r(phi)`` for SoA ``phi (3, ...)`` -> two ``(3, 3, ...)``.

    Rodrigues with ``(phi^)^2 = phi phi^T - theta^2 I``: ``Exp = I + A phi^ + B (phi^)^2``,
    ``J_r = I - B phi^ + C (phi^)^2`` (A, B, C as in geometry.so3, Taylor series for small angles).
    """
    theta2 = (phi * phi).sum(0)
    small = theta2 < (1e-4 if phi.dtype == torch.float64 else 1e-2)
    n_small = int(small.sum())
    # Taylor series of (A, B, C) in theta^2, all three at once: c0 + theta^2 (c1 + theta^2 c2).
    c0, c1, c2 = (torch.tensor(c, dtype=phi.dtype, device=phi.device).reshape(3, *([1] * theta2.ndim))
                  for c in ((1.0, 0.5, 1.0 / 6), (-1.0 / 6, -1.0 / 24, -1.0 / 120), (1.0 / 120, 1.0 / 720, 1.0 / 5040)))
    ca, cb, cc = torch.addcmul(c1, theta2, c2).mul_(theta2).add_(c0).unbind(0)
    if n_small != small.numel():  # large angles somewhere: the closed forms there
        theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
        s, c = torch.sin(theta), torch.cos(theta)
        ca = torch.where(small, ca, s / theta)
        cb = torch.where(small, cb, (1 - c) / (theta * theta))
        cc = torch.where(small, cc, (theta - s) / (theta * theta * theta))
    outer = phi[:, None] * phi[None]
    sign = torch.tensor(_SKEW_SIGN, dtype=phi.dtype, device=phi.device).reshape(3, 3, *([1] * (phi.ndim - 1)))
    skew = phi[_SKEW_IDX.to(phi.device)] * sign
    rot = torch.addcmul(ca * skew, cb, outer)
    rot.diagonal(dim1=0, dim2=1).add_((1 - cb * theta2)[..., None])
    jr = torch.addcmul(cc * outer, cb, skew, value=-1.0)
    jr.diagonal(dim1=0, dim2=1).add_((1 - cc * theta2)[..., None])
    return rot, jr

def _chunk(
    g: torch.Tensor, a: torch.Tensor, dt: torch.Tensor, bg: torch.Tensor, ba: torch.Tensor,
    noise: ImuNoise, euler: bool,
) -> tuple[torch.Tensor, ...]:
    """Preintegrate C intervals given in SoA layout.

    g, a: (3, C, N) samples; dt: (C, K) step lengths, K = N - 1; bg, ba: (3, C) biases.
    Returns delta_R (C, 3, 3), alpha, beta (C, 3), cov (C, 9, 9) with the rotation rows/columns in
    start-frame axes (see :func:`_rotate_cov`), jac (C, 9, 6).
    """
    n_int, k = dt.shape
    dtype, device = g.dtype, g.device
    a0 = a[..., :-1] - ba[..., None]  # (3, C, K)
    a1 = a[..., 1:] - ba[..., None]
    w = g[..., :-1] - bg[..., None] if euler else 0.5 * (g[..., :-1] + g[..., 1:]) - bg[..., None]
    step, jr = _soa_exp_and_jr(w * dt)  # (3, 3, C, K)

    # The only sequential part: R_k+1 = R_k Exp(w_k dt_k), R_0 = I.
    rots = [torch.eye(3, dtype=dtype, device=device)[:, :, None].expand(3, 3, n_int), step[..., 0]]
    for i in range(1, k):
        rots.append(_soa_mm(rots[-1], step[..., i]))
    R_all = torch.stack(rots, -1)  # (3, 3, C, N)
    R_k, R_k1 = R_all[..., :-1], R_all[..., 1:]
    Ra0 = (R_k * a0[None]).sum(1)  # (3, C, K): accelerations in the start frame b0
    Ra1 = (R_k1 * a1[None]).sum(1)
    acc = Ra0 if euler else 0.5 * (Ra0 + Ra1)

    # Paper Sec. 3.1 / DESIGN §5: beta_k+1 = beta_k + a dt, alpha_k+1 = alpha_k + beta_k dt + a dt^2/2
    # (pitfall 1: alpha is the double integral, the beta_k dt term included).
    zero = torch.zeros(3, n_int, 1, dtype=dtype, device=device)
    dbeta = acc * dt
    beta_nodes = torch.cat((zero, torch.cumsum(dbeta, -1)), -1)  # (3, C, N)
    dalpha = (beta_nodes[..., :-1] + 0.5 * dbeta) * dt
    alpha_nodes = torch.cat((zero, torch.cumsum(dalpha, -1)), -1)
    alpha, beta = alpha_nodes[..., -1], beta_nodes[..., -1]  # (3, C)
    R_N = R_all[..., -1]  # (3, 3, C)

    # Noise inputs per step in start-frame coordinates (divided by dt, so dt = 0 steps are finite):
    # gyro noise -> rotation G = R_k+1 J_r and, through the transition to the end, position/velocity
    # rows -[x]^ G, -[y]^ G; accel noise -> velocity v_a = R_k (euler) or (R_k + R_k+1)/2 (midpoint)
    # and position c v_a.
    G = _soa_mm(R_k1, jr)  # (3, 3, C, K)
    v_a = R_k if euler else 0.5 * (R_k + R_k1)
    t_rest = dt.sum(-1, keepdim=True) - torch.cumsum(dt, -1)  # (C, K): time from node k+1 to the end
    cst = 0.5 * dt + t_rest  # position gain of a velocity input
    b_next = beta_nodes[..., 1:]
    x = alpha[..., None] - alpha_nodes[..., 1:] - b_next * t_rest  # d_alpha of the closed form
    y = beta[..., None] - b_next  # d_beta
    if not euler:  # the midpoint's gyro noise also moves R_k+1 a1: v_g = -[R_k+1 a1]^ G dt / 2
        h = (0.5 * dt) * Ra1
        x = x + cst * h
        y = y + h
    xy = torch.stack((x, y))  # (2, 3, C, K)
    # m = -[xy]^ G column by column: rows 3:6 (position) and 6:9 (velocity) of the gyro input.
    m = xy[:, _P2, None] * G[_P1, :][None] - xy[:, _P1, None] * G[_P2, :][None]  # (2, 3, 3, C, K)

    # Bias errors act as constant negative measurement errors (Forster Eq. 69-70): J = -sum_k dt_k M_k;
    # the rotation rows go back to the right tangent at the end with R_N^T.
    R_N_T = R_N.transpose(0, 1)
    jac_rg = -_soa_mm(R_N_T, (G * dt).sum(-1))  # (3, 3, C)
    jac_xg = -(m * dt).sum(-1)  # (2, 3, 3, C)
    jac_aa = -(v_a * (cst * dt)).sum(-1)
    jac_ba = -(v_a * dt).sum(-1)
    jac_g = torch.cat((jac_rg, jac_xg.reshape(6, 3, n_int)))  # (9, 3, C)
    jac_a = torch.cat((torch.zeros_like(jac_aa), jac_aa, jac_ba))
    jac = torch.cat((jac_g, jac_a), 1).permute(2, 0, 1)  # (C, 9, 6)

    # Discrete noise variance sigma^2 / dt on inputs B = dt M: cov = sum_k dt_k sigma^2 M_k M_k^T
    # (Forster Eq. 63) = one batched product of the (9, 6K) stack [sqrt(dt_k) sigma M_k]_k with its
    # transpose. The stack is written straight into the (C, 9, 6, K) layout the product wants.
    sg = torch.sqrt(dt) * noise.gyro_noise  # (C, K)
    sa = torch.sqrt(dt) * noise.accel_noise
    stack = torch.empty(n_int, 9, 6, k, dtype=dtype, device=device)
    view = stack.permute(1, 2, 0, 3)  # (9, 6, C, K)
    view[0:3, 3:6] = 0.0  # accel noise does not reach the rotation
    view[0:3, 0:3] = G * sg
    view[3:9, 0:3] = m.reshape(6, 3, n_int, k) * sg
    va_s = v_a * sa
    view[3:6, 3:6] = va_s * cst
    view[6:9, 3:6] = va_s
    flat = stack.reshape(n_int, 9, 6 * k)
    p = flat @ flat.transpose(1, 2)  # (C, 9, 9), rotation rows still in start-frame axes
    return R_N.permute(2, 0, 1), alpha.T, beta.T, p, jac


def _rotate_cov(p: torch.Tensor, delta_R: torch.Tensor) -> torch.Tensor:
    """Rotation rows/columns of ``p (B, 9, 9)`` from start-frame axes to the right tangent at the
    end: ``D p D^T`` with ``D = diag(R_N^T, I, I)``, ``delta_R = R_N (B, 3, 3)``; symmetrised."""
    rt = delta_R.transpose(1, 2)
    p = torch.cat((rt @ p[:, 0:3], p[:, 3:]), 1)
    p = torch.cat((p[:, :, 0:3] @ delta_R, p[:, :, 3:]), 2)
    return 0.5 * (p + p.transpose(1, 2))


# Intervals per chunk: the largest temporaries are ~54 values per step, so C * K ~ 4096 steps keeps
# a chunk's working set around the L2 cache size (2 MB per core on the benchmark machine).
_CHUNK_STEPS = 4096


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
        Differentiable w.r.t. the biases and the samples (plain torch operations).

    Only the running rotation product is sequential (N-1 small matrix products). The covariance
    and bias Jacobians use the closed-form transition of the error state in *start-frame*
    coordinates (rotation error ``dtheta = delta_R_k dphi_k``), where step k's transition is
    ``[[I, 0, 0], [-[a_k]^ dt^2/2, I, dt I], [-[a_k]^ dt, 0, I]]`` with ``a_k`` the step's mean
    acceleration rotated into b0 (``[R a]^ R = R [a]^``). Their product from step k+1 to the end is
    ``[[I, 0, 0], [-[d_alpha]^, I, T I], [-[d_beta]^, 0, I]]`` with ``d_beta = beta_N - beta_k+1``,
    ``T = t_N - t_k+1`` and ``d_alpha = alpha_N - alpha_k+1 - beta_k+1 T``, so
    ``cov = sum_k Phi_k B_k Q_k B_k^T Phi_k^T`` and ``J = -sum_k Phi_k B_k`` are one batched
    product each (equal to the step-by-step recursion of Forster Eq. 63/69-70, see docs/MATHS.md).
    Internally the samples are laid out component-major (structure of arrays) and processed in
    chunks of intervals (docs/PERFORMANCE.md).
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
    if n < 2:  # a single sample: nothing to integrate
        eye3 = torch.eye(3, dtype=dtype, device=device)
        zeros = torch.zeros(*batch, 3, 3, dtype=dtype, device=device)
        zvec = torch.zeros(*batch, 3, dtype=dtype, device=device)
        return Preintegration(
            eye3.expand(*batch, 3, 3), zvec, zvec, torch.zeros(batch, dtype=dtype, device=device),
            torch.zeros(*batch, 9, 9, dtype=dtype, device=device), zeros, zeros, zeros, zeros, zeros, bg, ba,
        )
    dt = dts_all.to(device=device, dtype=dtype).reshape(-1, n - 1)  # (B, K), K = N - 1 steps
    g_soa = gyro.reshape(-1, n, 3).permute(2, 0, 1)  # (3, B, N) views
    a_soa = accel.reshape(-1, n, 3).permute(2, 0, 1)
    bg_soa, ba_soa = bg.reshape(-1, 3).T, ba.reshape(-1, 3).T  # (3, B)
    n_total = dt.shape[0]
    size = max(1, _CHUNK_STEPS // (n - 1))
    parts = [
        _chunk(g_soa[:, s : s + size].contiguous(), a_soa[:, s : s + size].contiguous(), dt[s : s + size],
               bg_soa[:, s : s + size], ba_soa[:, s : s + size], noise, scheme == "euler")
        for s in range(0, n_total, size)
    ]
    delta_R, alpha, beta, cov, jac = (torch.cat(p) if len(parts) > 1 else p[0] for p in zip(*parts))
    cov = _rotate_cov(cov, delta_R).reshape(*batch, 9, 9)
    delta_R = delta_R.reshape(*batch, 3, 3)
    jac = jac.reshape(*batch, 9, 6)
    jac_g, jac_a = jac[..., 0:3], jac[..., 3:6]
    return Preintegration(
        delta_R=delta_R,
        alpha=alpha.reshape(*batch, 3),
        beta=beta.reshape(*batch, 3),
        dt=dt.sum(-1).reshape(batch),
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
