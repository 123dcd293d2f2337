"""Per-pair camera-centric EKF fusion: ``fuse_interval`` (the training mode of the paper, Sec. 3.2).

One call propagates an 18-state error-state EKF over the IMU samples between frames k and k+1
(:mod:`.propagation`), updates it with the pose network's relative pose and covariance
(:mod:`.update`), injects the correction on the manifold (``R <- R Exp(dphi)``) and returns the
fused ``T_ck_ck1`` with its covariance, the IMU-only prior, and ``v``/``g`` re-expressed in c_k+1.
Everything is batched over B intervals and differentiable (w.r.t. the measurement, its covariance,
``v``, ``g``, biases and the IMU samples).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dynadepth_core.ekf.config import (
    SL_BA,
    SL_BG,
    SL_G,
    SL_P,
    SL_PHI,
    SL_V,
    STATE_DIM,
    EkfConfig,
    initial_covariance,
    noise_diagonal,
    noise_diagonal_np,
)
from dynadepth_core.ekf.errors import EkfError
from dynadepth_core.ekf.ops import NUMPY, TORCH, Array, Ops
from dynadepth_core.ekf.propagation import NominalState, propagate
from dynadepth_core.ekf.update import (
    UpdateResult,
    measurement_jacobian,
    measurement_model,
    nonholonomic_model,
    speed_model,
    update,
    vertical_speed_model,
)
from dynadepth_core.imu.types import ImuInterval, ImuNoise

__all__ = ["FusionResult", "VelocityAiding", "carry_covariance", "fuse_interval", "run_filter", "run_filter_numpy"]


@dataclass
class VelocityAiding:
    """Velocity measurements of one batch of intervals, applied after the pose-net update (node mode).

    speed (B,) [m/s]: a speed sensor (GNSS ``|v|``: frame-free, needs no heading) read at the IMU
        sample ``speed_index`` (B,) int of the interval, ``speed_tau_s`` (B,) [s] before its end;
        ``speed_var`` (B,) [(m/s)^2]; ``speed_gate``: chi^2 (1 dof) gate on its NIS (None: never).
    vertical_speed (B,) [m/s], vertical_var (B,): the GNSS's up component at the same time, along the
        filter's gravity (frame-free too; :func:`.update.vertical_speed_model`), gated alike; or None.
    R_base_b (B,3,3): base_link-from-IMU rotation for the wheeled-vehicle pseudo-measurement "no
        side slip, no vertical speed" (:func:`.update.nonholonomic_model`) with variance
        ``nonholonomic_var`` [(m/s)^2] per axis; None = off (handheld rigs and drones violate it).
        ``nonholonomic_vertical_var`` [(m/s)^2]: the vertical axis's own variance (None: ``nonholonomic_var``).
    All arrays of the back end in use (torch tensors for :func:`run_filter`, numpy for
    :func:`run_filter_numpy`, where a leading batch axis of 1 is added if missing).
    """

    speed: Array | None = None
    speed_var: Array | None = None
    speed_index: Array | None = None
    speed_tau_s: Array | None = None
    speed_gate: float | None = None
    vertical_speed: Array | None = None
    vertical_var: Array | None = None
    R_base_b: Array | None = None
    nonholonomic_var: float = 0.01
    nonholonomic_vertical_var: float | None = None


@dataclass
class FusionResult:
    """Output of :func:`fuse_interval` for B intervals (frames c_k -> c_k+1).

    T_ck_ck1 (B,4,4): fused relative pose (maps points of c_k+1 into c_k).
    cov_pose (B,6,6): covariance of ``[Log R_ck_ck1, p_ck_ck1]`` (rad, m; the measurement's
        coordinates, order [rotation, translation]) of the fused pose.
    T_ck_ck1_prior (B,4,4), cov_pose_prior (B,6,6): the IMU-only propagation, same coordinates.
    v_ck1 (B,3) [m/s], g_ck1 (B,3) [m/s^2]: fused IMU velocity at t_k+1 and gravity, in c_k+1 axes.
    bias_gyro (B,3) [rad/s], bias_accel (B,3) [m/s^2]: fused biases (IMU frame).
    P (B,18,18): posterior error-state covariance at t_k+1 in c_k coordinates
        (order ``[dphi, dp, dv, dg, db_g, db_a]``); P_prior (B,18,18) before the update.
    P_next (B,18,18): P carried to the next interval (v, g re-expressed in c_k+1; pose block zero).
    gain_norm (B,): ``||H K||_F / sqrt(6)`` in [0, ~1]: fraction of the measurement taken.
    innovation (B,6): ``xi - h(x_prior)``; nis (B,): ``innovation^T S^-1 innovation`` (chi^2, 6 dof).
    dt_s (B,): interval length [s].
    accepted (B,) bool: the measurement was used (False: none given, or rejected by ``gate_nis``).
    speed_innovation (B,) [m/s], speed_nis (B,), speed_accepted (B,) bool: the speed update of
    :class:`VelocityAiding` (None without one).
    Arrays are torch tensors from :func:`run_filter`/:func:`fuse_interval` and float64 numpy
    arrays from :func:`run_filter_numpy` (the same code, :mod:`.ops`).
    """

    T_ck_ck1: Array
    cov_pose: Array
    T_ck_ck1_prior: Array
    cov_pose_prior: Array
    v_ck1: Array
    g_ck1: Array
    bias_gyro: Array
    bias_accel: Array
    P: Array
    P_prior: Array
    P_next: Array
    gain_norm: Array
    innovation: Array
    nis: Array
    dt_s: Array
    accepted: Array | None = None
    speed_innovation: Array | None = None
    speed_nis: Array | None = None
    speed_accepted: Array | None = None


def _batched(x: torch.Tensor | None, name: str, tail: tuple[int, ...], batch: int) -> torch.Tensor | None:
    """Check ``x`` is ``(B, *tail)`` or ``tail`` (broadcast); return it as ``(B, *tail)``."""
    if x is None:
        return None
    if not isinstance(x, torch.Tensor):
        shape = ", ".join(map(str, tail))
        raise EkfError(f"{name} must be a torch.Tensor of shape (B, {shape}), got {type(x).__name__}")
    if tuple(x.shape) == tail:
        return x.expand(batch, *tail)
    if x.dim() != len(tail) + 1 or tuple(x.shape[1:]) != tail or x.shape[0] != batch:
        shape = ", ".join(map(str, tail))
        raise EkfError(f"{name} must have shape (B={batch}, {shape}) or ({shape}), got {tuple(x.shape)}")
    return x


def _check_finite(named: dict[str, torch.Tensor | None]) -> None:
    for name, x in named.items():
        if x is not None and not bool(torch.isfinite(x).all()):
            raise EkfError(f"{name} contains NaN or inf: drop or repair that sample/prediction before fusing")


def run_filter(
    interval: ImuInterval,
    T_cb: torch.Tensor,
    v_ck: torch.Tensor,
    g_ck: torch.Tensor,
    noise: ImuNoise,
    meas_phi: torch.Tensor | None,
    meas_p: torch.Tensor | None,
    meas_cov: torch.Tensor | None,
    P0: torch.Tensor | None = None,
    bias_gyro: torch.Tensor | None = None,
    bias_accel: torch.Tensor | None = None,
    config: EkfConfig | None = None,
    gate_nis: float | None = None,
    aiding: VelocityAiding | None = None,
) -> FusionResult:
    """:func:`fuse_interval` with an optional measurement: all three ``meas_*`` None means
    propagation only (the result's fused fields then equal the prior, gain 0, NaN innovation/NIS).

    gate_nis: chi^2 threshold (6 dof) on the NIS; an item whose NIS exceeds it keeps its IMU prior
    (``accepted`` False). None (default, training) never gates."""
    config = config or EkfConfig()
    if not isinstance(interval, ImuInterval):
        raise EkfError(f"interval must be an ImuInterval, got {type(interval).__name__}")
    gyro, accel = interval.gyro, interval.accel
    if gyro.dim() != 3 or gyro.shape[-1] != 3 or accel.shape != gyro.shape or gyro.shape[1] < 1:
        raise EkfError(
            f"interval.gyro/accel must both be (B, N>=1, 3), got {tuple(gyro.shape)} and {tuple(accel.shape)}; "
            "use stack_intervals() to batch single intervals"
        )
    has_meas = [x is not None for x in (meas_phi, meas_p, meas_cov)]
    if any(has_meas) and not all(has_meas):
        raise EkfError("pass all of meas_phi, meas_p, meas_cov (update) or none of them (propagation only)")
    batch = gyro.shape[0]
    T_cb_b = _batched(T_cb, "T_cb", (4, 4), batch)
    v0 = _batched(v_ck, "v_ck", (3,), batch)
    g0 = _batched(g_ck, "g_ck", (3,), batch)
    mphi = _batched(meas_phi, "meas_phi", (3,), batch)
    mp = _batched(meas_p, "meas_p", (3,), batch)
    mcov = _batched(meas_cov, "meas_cov", (6, 6), batch)
    P0_b = _batched(P0, "P0", (STATE_DIM, STATE_DIM), batch)
    bg = _batched(bias_gyro, "bias_gyro", (3,), batch)
    ba = _batched(bias_accel, "bias_accel", (3,), batch)
    assert T_cb_b is not None and v0 is not None and g0 is not None
    floats = [t for t in (gyro, accel, T_cb_b, v0, g0, mphi, mp, mcov, P0_b, bg, ba) if t is not None]
    dtype = floats[0].dtype
    for t in floats[1:]:
        dtype = torch.promote_types(dtype, t.dtype)
    if not dtype.is_floating_point:
        raise EkfError(f"EKF inputs must be floating point (float32/float64), got {dtype}")
    device = gyro.device
    if config.check_finite:
        _check_finite({"interval.gyro": gyro, "interval.accel": accel, "T_cb": T_cb_b, "v_ck": v0, "g_ck": g0,
                       "meas_phi": mphi, "meas_p": mp, "meas_cov": mcov, "P0": P0_b, "bias_gyro": bg,
                       "bias_accel": ba})

    def cast(t: torch.Tensor) -> torch.Tensor:
        return t.to(device=device, dtype=dtype)

    zeros3 = torch.zeros(batch, 3, dtype=dtype, device=device)
    bg = zeros3 if bg is None else cast(bg)
    ba = zeros3 if ba is None else cast(ba)
    P_init = initial_covariance(config, batch, dtype, device) if P0_b is None else cast(P0_b)
    dt = interval.dt().to(device=device, dtype=dtype)
    return _filter_core(
        TORCH, cast(gyro), cast(accel), dt, cast(T_cb_b), cast(v0), cast(g0), bg, ba, P_init,
        noise_diagonal(noise, dtype, device), None if mphi is None else cast(mphi), None if mp is None else cast(mp),
        None if mcov is None else cast(mcov), config.qd_rule, config.jitter_for(dtype), gate_nis, aiding,
    )


def _filter_core(
    ops: Ops, gyro: Array, accel: Array, dt: Array, T_cb: Array, v0: Array, g0: Array, bg: Array, ba: Array,
    P_init: Array, q_diag: Array, mphi: Array | None, mp: Array | None, mcov: Array | None, qd_rule: str,
    jitter: float, gate_nis: float | None, aiding: VelocityAiding | None = None,
) -> FusionResult:
    """Propagate, update (optionally NIS-gated), inject and carry: the one implementation of the
    filter step, for either back end (:mod:`.ops`). Inputs already validated, batched, same dtype."""
    batch = gyro.shape[0]
    R_cb, p_cb = T_cb[:, :3, :3], T_cb[:, :3, 3]
    R_bc = ops.swap(R_cb)
    p_bc = -(R_bc @ p_cb[..., None])[..., 0]
    nominal, P_prior = propagate(gyro, accel, dt, R_cb, p_cb, v0, g0, bg, ba, P_init, q_diag, qd_rule, ops)

    phi_prior, p_prior = measurement_model(nominal.R_ck_bt, nominal.p_ck_bt, R_bc, p_bc, ops)
    H_prior = measurement_jacobian(phi_prior, nominal.R_ck_bt, R_cb, p_bc, ops)
    cov_prior = H_prior @ P_prior @ ops.swap(H_prior)
    T_prior = ops.make_transform(nominal.R_ck_bt @ R_bc, p_prior)

    accepted = ops.full((batch,), 1.0, gyro) > 0.5
    if mphi is None or mp is None or mcov is None:
        post, P_post = nominal, P_prior
        nan6 = ops.full((batch, 6), float("nan"), gyro)
        innovation, nis, gain = nan6, nan6[:, 0], ops.zeros((batch,), gyro)
        accepted = ~accepted
    else:
        innovation = ops.cat((mphi - phi_prior, mp - p_prior), -1)
        upd = update(P_prior, H_prior, innovation, 0.5 * (mcov + ops.swap(mcov)), jitter, ops)
        # chi^2 gate (6 dof): an innovation this unlikely under S is an outlier; keep the prior.
        dx, P_post, accepted = _gate(upd, P_prior, gate_nis, ops)
        nis, gain = upd.nis, upd.gain_norm
        if gate_nis is not None:
            gain = ops.where(accepted, gain, 0.0 * gain)
        post = _inject(nominal, dx, ops)
    speed_innov = speed_nis = speed_acc = None
    if aiding is not None:
        post, P_post, speed_innov, speed_nis, speed_acc = _apply_aiding(nominal, post, P_post, aiding, jitter, ops)

    phi_post, p_post = measurement_model(post.R_ck_bt, post.p_ck_bt, R_bc, p_bc, ops)
    H_post = measurement_jacobian(phi_post, post.R_ck_bt, R_cb, p_bc, ops)
    cov_pose = H_post @ P_post @ ops.swap(H_post)
    R_ck_ck1 = post.R_ck_bt @ R_bc
    R_ck1_ck = ops.swap(R_ck_ck1)
    v_ck1 = (R_ck1_ck @ post.v_ck[..., None])[..., 0]
    g_ck1 = (R_ck1_ck @ post.g_ck[..., None])[..., 0]
    return FusionResult(
        T_ck_ck1=ops.make_transform(R_ck_ck1, p_post),
        cov_pose=0.5 * (cov_pose + ops.swap(cov_pose)),
        T_ck_ck1_prior=T_prior,
        cov_pose_prior=0.5 * (cov_prior + ops.swap(cov_prior)),
        v_ck1=v_ck1,
        g_ck1=g_ck1,
        bias_gyro=post.bias_gyro,
        bias_accel=post.bias_accel,
        P=P_post,
        P_prior=P_prior,
        P_next=carry_covariance(P_post, R_cb, R_ck1_ck, v_ck1, g_ck1, ops),
        gain_norm=gain,
        innovation=innovation,
        nis=nis,
        dt_s=nominal.dt_s,
        accepted=accepted,
        speed_innovation=speed_innov,
        speed_nis=speed_nis,
        speed_accepted=speed_acc,
    )


def _take_sample(x: Array, index: Array) -> Array:
    """``x[b, index[b]]`` for x (B,N,3) and an int index (B,) of either back end."""
    if isinstance(x, np.ndarray):
        return x[np.arange(x.shape[0]), np.asarray(index, dtype=np.int64)]
    return x[torch.arange(x.shape[0], device=x.device), index.to(device=x.device, dtype=torch.long)]


def _gate(upd: UpdateResult, P: Array, gate: float | None, ops: Ops) -> tuple[Array, Array, Array]:
    """An update kept only where its NIS passes the chi^2 ``gate`` (None: everywhere, untouched):
    the correction ``dx``, the covariance (the prior ``P`` where rejected) and ``accepted`` (B,)."""
    if gate is None:
        return upd.dx, upd.P, ops.full(upd.nis.shape, 1.0, upd.nis) > 0.5
    accepted = upd.nis <= gate
    return ops.where(accepted[:, None], upd.dx, 0.0 * upd.dx), ops.where(accepted[:, None, None], upd.P, P), accepted


def _apply_aiding(
    nominal: NominalState, post: NominalState, P: Array, aid: VelocityAiding, jitter: float, ops: Ops
) -> tuple[NominalState, Array, Array | None, Array | None, Array | None]:
    """Sequential updates with the speed and the non-holonomic pseudo-measurement (after the pose net's)."""
    innov_out = nis_out = acc_out = None
    if aid.speed is not None:
        assert aid.speed_var is not None and aid.speed_index is not None and aid.speed_tau_s is not None
        assert nominal.v_samples is not None
        dv_after = nominal.v_ck - _take_sample(nominal.v_samples, aid.speed_index)
        h, H = speed_model(post.v_ck, dv_after, aid.speed_tau_s, ops)
        innovation = aid.speed[:, None] - h
        upd = update(P, H, innovation, aid.speed_var[:, None, None], jitter, ops)
        dx, P, accepted = _gate(upd, P, aid.speed_gate, ops)
        post = _inject(post, dx, ops)
        innov_out, nis_out, acc_out = innovation[:, 0], upd.nis, accepted
        if aid.vertical_speed is not None and aid.vertical_var is not None:
            hv, Hv = vertical_speed_model(post.v_ck, dv_after, aid.speed_tau_s, post.g_ck, ops)
            upd_v = update(P, Hv, aid.vertical_speed[:, None] - hv, aid.vertical_var[:, None, None], jitter, ops)
            dx_v, P, _ = _gate(upd_v, P, aid.speed_gate, ops)
            post = _inject(post, dx_v, ops)
    if aid.R_base_b is not None:
        h2, H2 = nonholonomic_model(post.R_ck_bt, post.v_ck, aid.R_base_b, ops)
        if aid.nonholonomic_vertical_var is None:
            R2 = ops.eye(2, h2) * aid.nonholonomic_var + 0.0 * H2[:, :, :2]
        else:  # diag(sideways, vertical)
            per_axis = ops.cat((ops.full((1,), aid.nonholonomic_var, h2),
                                ops.full((1,), aid.nonholonomic_vertical_var, h2)), 0)
            R2 = ops.eye(2, h2) * per_axis + 0.0 * H2[:, :, :2]
        upd2 = update(P, H2, -h2, R2, jitter, ops)
        post, P = _inject(post, upd2.dx, ops), upd2.P
    return post, P, innov_out, nis_out, acc_out


def run_filter_numpy(
    stamps_ns: np.ndarray,
    gyro: np.ndarray,
    accel: np.ndarray,
    T_cb: np.ndarray,
    v_ck: np.ndarray,
    g_ck: np.ndarray,
    noise: ImuNoise,
    meas_phi: np.ndarray | None,
    meas_p: np.ndarray | None,
    meas_cov: np.ndarray | None,
    P0: np.ndarray | None = None,
    bias_gyro: np.ndarray | None = None,
    bias_accel: np.ndarray | None = None,
    config: EkfConfig | None = None,
    gate_nis: float | None = None,
    aiding: VelocityAiding | None = None,
) -> FusionResult:
    """:func:`run_filter` for ONE interval on float64 numpy (the node's per-frame path): the same
    code (:func:`_filter_core`) on the numpy back end, ~10x less dispatch overhead than torch.

    stamps_ns (N,) int ns exactly spanning [t_k, t_k+1] (endpoints interpolated, as
    ``imu.slice_interval``), gyro/accel (N,3); T_cb (4,4); v_ck, g_ck, biases (3,); P0 (18,18);
    meas_phi, meas_p (3,), meas_cov (6,6) or all None (propagation only); aiding: optional
    :class:`VelocityAiding` of scalars / (3,3) (batched here). Returns a
    :class:`FusionResult` of numpy arrays with a leading batch axis of 1.
    """
    config = config or EkfConfig()
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    if stamps.shape[0] < 2 or np.asarray(gyro).shape != (stamps.shape[0], 3) or np.asarray(accel).shape != (
        stamps.shape[0], 3
    ):
        raise EkfError(
            f"run_filter_numpy needs stamps (N>=2,) and gyro/accel (N, 3), got {stamps.shape}, "
            f"{np.asarray(gyro).shape}, {np.asarray(accel).shape}"
        )
    has_meas = [x is not None for x in (meas_phi, meas_p, meas_cov)]
    if any(has_meas) and not all(has_meas):
        raise EkfError("pass all of meas_phi, meas_p, meas_cov (update) or none of them (propagation only)")

    def f64(x: np.ndarray | None, shape: tuple[int, ...], name: str) -> np.ndarray | None:
        if x is None:
            return None
        arr = np.asarray(x, dtype=np.float64)
        if arr.shape != shape:
            raise EkfError(f"{name} must have shape {shape}, got {arr.shape}")
        if config.check_finite and not np.isfinite(arr).all():
            raise EkfError(f"{name} contains NaN or inf: drop or repair that sample/prediction before fusing")
        return arr[None]

    g, a = f64(gyro, (stamps.shape[0], 3), "gyro"), f64(accel, (stamps.shape[0], 3), "accel")
    T, v, gr = f64(T_cb, (4, 4), "T_cb"), f64(v_ck, (3,), "v_ck"), f64(g_ck, (3,), "g_ck")
    zeros = np.zeros((1, 3))
    bg = f64(bias_gyro, (3,), "bias_gyro")
    ba = f64(bias_accel, (3,), "bias_accel")
    P = f64(P0, (STATE_DIM, STATE_DIM), "P0")
    if P is None:
        P = initial_covariance(config, 1, torch.float64).numpy()
    assert g is not None and a is not None and T is not None and v is not None and gr is not None
    dt = (np.diff(stamps).astype(np.float64) * 1e-9)[None]
    return _filter_core(
        NUMPY, g, a, dt, T, v, gr, zeros if bg is None else bg, zeros if ba is None else ba, P,
        noise_diagonal_np(noise), f64(meas_phi, (3,), "meas_phi"), f64(meas_p, (3,), "meas_p"),
        f64(meas_cov, (6, 6), "meas_cov"), config.qd_rule, config.jitter_for(torch.float64), gate_nis,
        None if aiding is None else _aiding_np(aiding, stamps.shape[0]),
    )


def _aiding_np(aid: VelocityAiding, samples: int) -> VelocityAiding:
    """Batch (axis of 1) and check a numpy :class:`VelocityAiding` for :func:`run_filter_numpy`."""

    def vec(x: Any, name: str) -> np.ndarray:
        arr = np.asarray(x, dtype=np.float64).reshape(-1)
        if arr.shape != (1,) or not np.isfinite(arr).all():
            raise EkfError(f"VelocityAiding.{name} must be one finite number, got {x!r}")
        return arr

    speed = var = index = tau = None
    if aid.speed is not None:
        speed, var, tau = vec(aid.speed, "speed"), vec(aid.speed_var, "speed_var"), vec(aid.speed_tau_s, "speed_tau_s")
        if not var[0] > 0:
            raise EkfError(f"VelocityAiding.speed_var must be > 0, got {var[0]}")
        index = np.asarray(aid.speed_index, dtype=np.int64).reshape(-1)
        if index.shape != (1,) or not 0 <= int(index[0]) < samples:
            raise EkfError(f"VelocityAiding.speed_index must be a sample index in [0, {samples}), "
                           f"got {aid.speed_index}")
    vs = vv = None
    if aid.speed is not None and aid.vertical_speed is not None:
        vs, vv = vec(aid.vertical_speed, "vertical_speed"), vec(aid.vertical_var, "vertical_var")
        if not vv[0] > 0:
            raise EkfError(f"VelocityAiding.vertical_var must be > 0, got {vv[0]}")
    R = None
    if aid.R_base_b is not None:
        R = np.asarray(aid.R_base_b, dtype=np.float64).reshape(1, 3, 3)
        if not aid.nonholonomic_var > 0:
            raise EkfError(f"VelocityAiding.nonholonomic_var must be > 0, got {aid.nonholonomic_var}")
        if aid.nonholonomic_vertical_var is not None and not aid.nonholonomic_vertical_var > 0:
            raise EkfError(f"VelocityAiding.nonholonomic_vertical_var must be > 0 or None, got "
                           f"{aid.nonholonomic_vertical_var}")
    vvar = None if aid.nonholonomic_vertical_var is None else float(aid.nonholonomic_vertical_var)
    return VelocityAiding(speed, var, index, tau, aid.speed_gate, vs, vv, R, float(aid.nonholonomic_var), vvar)


def fuse_interval(
    interval: ImuInterval,
    T_cb: torch.Tensor,
    v_ck: torch.Tensor,
    g_ck: torch.Tensor,
    meas_phi: torch.Tensor,
    meas_p: torch.Tensor,
    meas_cov: torch.Tensor,
    noise: ImuNoise,
    P0: torch.Tensor | None = None,
    bias_gyro: torch.Tensor | None = None,
    bias_accel: torch.Tensor | None = None,
    config: EkfConfig | None = None,
) -> FusionResult:
    """Fuse the IMU motion of B intervals with a pose measurement each (paper Sec. 3.2).

    interval: :class:`ImuInterval` with stamps (B,N) int64 ns, gyro (B,N,3) rad/s, accel (B,N,3)
        m/s^2 specific force in the IMU frame b, mask (B,N); padding (dt = 0) changes nothing.
    T_cb (B,4,4) or (4,4): IMU -> camera extrinsics.
    v_ck (B,3): IMU velocity at t_k in c_k axes [m/s]; g_ck (B,3): gravity in c_k axes, pointing up
        (|g| ~ 9.81 m/s^2).
    meas_phi (B,3) rad, meas_p (B,3) m: the pose net's ``T_ck_ck1`` as rotation vector + translation;
    meas_cov (B,6,6): its covariance, order [rotation, translation] (symmetrised here).
    noise: continuous IMU noise densities (``Q_c`` of the paper).
    P0 (B,18,18) | None: initial error covariance; default from ``config`` (DESIGN.md section 5).
    bias_gyro, bias_accel (B,3) | None: nominal biases (default zero).
    config: :class:`EkfConfig` (initial variances, jitter, finiteness check).
    Returns a :class:`FusionResult`. dtype is the promotion of the inputs; device is the IMU's.
    """
    return run_filter(interval, T_cb, v_ck, g_ck, noise, meas_phi, meas_p, meas_cov, P0, bias_gyro, bias_accel, config)


def _inject(nominal: NominalState, dx: Array, ops: Ops = TORCH) -> NominalState:
    """Apply the error-state correction on the manifold: ``R <- R Exp(dphi)``, the rest additive."""
    return NominalState(
        R_ck_bt=nominal.R_ck_bt @ ops.so3_exp(dx[:, SL_PHI]),
        p_ck_bt=nominal.p_ck_bt + dx[:, SL_P],
        v_ck=nominal.v_ck + dx[:, SL_V],
        g_ck=nominal.g_ck + dx[:, SL_G],
        bias_gyro=nominal.bias_gyro + dx[:, SL_BG],
        bias_accel=nominal.bias_accel + dx[:, SL_BA],
        dt_s=nominal.dt_s,
    )


def carry_covariance(
    P: Array, R_cb: Array, R_ck1_ck: Array, v_ck1: Array, g_ck1: Array, ops: Ops = TORCH
) -> Array:
    """Re-express the posterior covariance for the next interval (recursive mode).

    With ``R_ck_bk1 = R_hat Exp(dphi)`` the new-frame velocity ``v' = R_cb R_ck_bk1^T v`` has the
    error ``dv' = [v']x R_cb dphi + R_ck1_ck dv`` (likewise g); the relative pose restarts at zero
    error in c_k+1 and the biases carry over. P (B,18,18), R_cb, R_ck1_ck (B,3,3), v_ck1, g_ck1 (B,3).
    """
    batch = P.shape[0]
    J = ops.zeros((batch, STATE_DIM, STATE_DIM), P)
    J[:, SL_V, SL_PHI] = ops.skew(v_ck1) @ R_cb
    J[:, SL_V, SL_V] = R_ck1_ck
    J[:, SL_G, SL_PHI] = ops.skew(g_ck1) @ R_cb
    J[:, SL_G, SL_G] = R_ck1_ck
    eye3 = ops.eye(3, P)
    J[:, SL_BG, SL_BG] = eye3
    J[:, SL_BA, SL_BA] = eye3
    out = J @ P @ ops.swap(J)
    return 0.5 * (out + ops.swap(out))
