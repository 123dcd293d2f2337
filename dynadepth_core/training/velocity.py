"""Where the IMU warp's velocity and gravity come from during training (issue #18, DESIGN.md §2).

Per frame at 10 Hz, ``v dt`` is ~1 m of the translation while the accelerometer's own part is ~5 mm:
whoever supplies v supplies the metric scale. The sources (``method.velocity_source``):

* ``gnss`` -- a GNSS receiver's *speed* (``/gnss/velocity``) fixes the scale, as in the paper.
  ``method.gnss_velocity`` says where the direction comes from:

  - ``vehicle`` (default, beyond the paper): the non-holonomic constraint of a wheeled vehicle --
    its velocity points along its forward axis (``base_link`` x; no side slip, no vertical
    velocity in the body frame: the classic land-vehicle INS aid, e.g. Dissanayake et al., IEEE
    T-RA 2001). So ``v_ck = s * f_c`` with ``s`` the GNSS speed and ``f_c`` the forward axis in
    camera axes (rigid mount). Gravity in c_k follows from the velocity equation of paper Eq. 5
    over the interval, ``g_ck = (R_cb beta - R_ck_ck1 v_ck1 + v_ck) / dt`` with the accelerometer
    term ``beta`` of the preintegration, and is then put on the 9.80665 sphere. Nothing here comes
    from the networks, so the EKF fuses two independent sources (vision vs GNSS + IMU + vehicle
    model). The velocity covariance is the GNSS speed variance along ``f_c`` and
    ``(nhc_frac * s + nhc_floor)^2`` across it (side slip, vertical suspension motion).
  - ``nets`` (the paper): M_v / M_g predict v and g from the image pair; L_vg ties ``|v|`` to the
    GNSS speed and ``|g|`` to 9.8087. Their prior variance is ``ekf.var_vel`` / ``ekf.var_grav``.

* ``imu`` -- no speed sensor: v, g and the scale come from visual-inertial alignment of the pose
  net's up-to-scale motion with the IMU preintegration over long windows (``training.alignment_table``).
* ``oracle`` -- the bag's ground-truth odometry (``/ground_truth/odom``): an **upper bound** for the
  results table only, never the default, never shipped.

Every function returns a :class:`~dynadepth_core.data.sample.VgPrior` (B, ...) for one interval of a
batch (:class:`~dynadepth_core.data.sample.Sample`): ``which = "prev"`` is [k-1, k] with v, g in
c_k-1, ``"next"`` is [k, k+1] in c_k.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dynadepth_core.data.sample import Sample, VgPrior, Which
from dynadepth_core.training.errors import TrainingError

__all__ = [
    "GNSS_VELOCITY", "GRAVITY_NORM", "VELOCITY_SOURCES", "NhcParams", "VgPrior", "alignment_vg", "gnss_vehicle_vg",
    "gt_vg_prev", "mean_gnss_step", "net_vg", "oracle_vg", "prior_covariance",
]

VELOCITY_SOURCES = ("gnss", "imu", "oracle")
GNSS_VELOCITY = ("vehicle", "nets")
GRAVITY_NORM = 9.80665
"""Standard gravity [m/s^2] for the sphere the estimated g is put on."""


@dataclass(frozen=True)
class NhcParams:
    """Non-holonomic constraint noise: across-track std ``frac * speed + floor`` [m/s]."""

    frac: float = 0.03
    floor_mps: float = 0.05


def _iso(var: float, like: torch.Tensor) -> torch.Tensor:
    eye = torch.eye(3, dtype=like.dtype, device=like.device)
    return (var * eye).expand(like.shape[0], 3, 3).clone()


def _R_cam(batch: Sample, which: Which) -> torch.Tensor:
    """``R_c_c'`` (B, 3, 3) of the interval from the gyro preintegration: ``R_cb dR R_bc``."""
    R_cb = batch.T_cb[..., :3, :3].float()
    return R_cb @ batch.interval(which).delta_R.float() @ R_cb.transpose(-1, -2)


def gnss_vehicle_vg(batch: Sample, which: Which, nhc: NhcParams) -> VgPrior:
    """``gnss`` + ``vehicle``: v from GNSS speed along the forward axis, g from Eq. 5 (module docstring).

    Uses the GNSS speed and variance (B, 3) at k-1, k, k+1, ``fwd_c (B, 3)``, ``T_cb`` and the
    interval's cached preintegration (``delta_R``, ``beta``, ``dt``).
    """
    if batch.gnss is None:
        raise TrainingError("velocity_source 'gnss' needs the GNSS speed in the batch (a BagDataset sample)")
    speed = batch.gnss.speed.float()
    svar = batch.gnss.var.float()
    f = torch.nn.functional.normalize(batch.fwd_c.float(), dim=-1)
    i0, i1 = (0, 1) if which == "prev" else (1, 2)
    s0, s1 = speed[:, i0], speed[:, i1]
    valid = torch.isfinite(s0) & torch.isfinite(s1)
    s0, s1 = torch.nan_to_num(s0), torch.nan_to_num(s1)
    v0 = s0[:, None] * f
    R = _R_cam(batch, which)
    v1_in_c0 = (R @ (s1[:, None] * f)[..., None])[..., 0]
    R_cb = batch.T_cb[..., :3, :3].float()
    beta_c = (R_cb @ batch.interval(which).beta.float()[..., None])[..., 0]
    dt = batch.interval(which).dt.float().clamp_min(1e-3)[:, None]
    g = (beta_c - v1_in_c0 + v0) / dt  # velocity part of Eq. 5: v1 = v0 + R_cb beta - g dt
    g = GRAVITY_NORM * torch.nn.functional.normalize(g, dim=-1)
    var_s = torch.nan_to_num(svar[:, i0], nan=1.0)
    var_perp = (nhc.frac * s0 + nhc.floor_mps) ** 2
    ff = f[:, :, None] * f[:, None, :]
    eye = torch.eye(3, dtype=f.dtype, device=f.device)
    cov_v = var_s[:, None, None] * ff + var_perp[:, None, None] * (eye - ff)
    # g's error is dominated by the speed difference over dt, along f: var ~ 2 var_s / dt^2
    var_g_along = (var_s + torch.nan_to_num(svar[:, i1], nan=1.0)) / dt[:, 0] ** 2
    cov_g = var_g_along[:, None, None] * ff + 0.01 * eye
    return VgPrior(v0, g, cov_v, cov_g, valid)


def net_vg(net: tuple[torch.Tensor, torch.Tensor] | None, var_vel: float, var_grav: float) -> VgPrior:
    """``gnss`` + ``nets``: the paper's M_v / M_g outputs with the configured prior variances."""
    if net is None:
        raise TrainingError("method.gnss_velocity 'nets' needs a model with vg_net 'shared' or 'separate'")
    v, g = net[0].float(), net[1].float()
    return VgPrior(v, g, _iso(var_vel, v), _iso(var_grav, v), torch.ones(v.shape[0], dtype=torch.bool))


def _gt_vg(batch: Sample) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth ``v_ck``, ``g_ck`` (B, 3) of the batch, or the error that names the missing topic."""
    gt = batch.gt
    if gt is None or gt.v_ck is None or gt.g_ck is None:
        raise TrainingError(
            "velocity_source 'oracle' needs ground-truth odometry (/ground_truth/odom) in the bags; "
            "use 'gnss' (a /gnss/velocity topic) or 'imu'"
        )
    return gt.v_ck, gt.g_ck


def oracle_vg(batch: Sample, which: Which, var_vel: float, var_grav: float) -> VgPrior:
    """``oracle``: ground-truth v, g (upper-bound row only). At k-1 they are derived from k and the IMU."""
    v_ck, g_ck = _gt_vg(batch)
    if which == "next":
        v, g = v_ck.float(), g_ck.float()
    else:
        v, g = gt_vg_prev(batch)
    valid = torch.isfinite(v).all(-1) & torch.isfinite(g).all(-1)
    return VgPrior(torch.nan_to_num(v), torch.nan_to_num(g), _iso(var_vel, v), _iso(var_grav, v), valid)


def gt_vg_prev(batch: Sample) -> tuple[torch.Tensor, torch.Tensor]:
    """v, g at k-1 in c_k-1 from the ground truth at k and the IMU over [k-1, k] (oracle only).

    In c_k-1 axes ``v_k = v_km1 + R_cb beta - g dt`` (Eq. 5, velocity part) and
    ``g_ckm1 = R_ckm1_ck g_ck``, so ``v_km1 = R_ckm1_ck v_ck - R_cb beta + g_ckm1 dt``.
    """
    v_ck, g_ck = _gt_vg(batch)
    R_cb = batch.T_cb[..., :3, :3].float()
    R = _R_cam(batch, "prev")
    g_ckm1 = (R @ g_ck.float()[..., None])[..., 0]
    v_k_in_km1 = (R @ v_ck.float()[..., None])[..., 0]
    beta_c = (R_cb @ batch.prev.beta.float()[..., None])[..., 0]
    dt = batch.prev.dt.float()[..., None]
    return v_k_in_km1 - beta_c + g_ckm1 * dt, g_ckm1


def alignment_vg(batch: Sample, which: Which) -> VgPrior:
    """``imu``: v, g (and covariances) the alignment table attached to the interval (``align``)."""
    prior = batch.interval(which).align
    if prior is None:
        raise TrainingError(
            "velocity_source 'imu' needs the visual-inertial alignment table's priors in the batch; "
            "the trainer attaches them (training.alignment_table.AlignmentTable.augment)"
        )
    return VgPrior(prior.v.float(), prior.g.float(), prior.cov_v.float(), prior.cov_g.float(), prior.valid.bool())


def prior_covariance(P0: torch.Tensor, prior: VgPrior) -> torch.Tensor:
    """The EKF's initial covariance ``P0 (B, 18, 18)`` with the source's v and g blocks put in."""
    from dynadepth_core.ekf.config import SL_G, SL_V

    P = P0.clone()
    P[:, SL_V, SL_V] = prior.cov_v.to(P)
    P[:, SL_G, SL_G] = prior.cov_g.to(P)
    return P


def mean_gnss_step(dataset: object, max_items: int = 20000) -> torch.Tensor | None:
    """(3,) [m] the training set's mean GNSS step ``speed * dt * f_c`` (``method.pose_trans_init``).

    A :class:`~dynadepth_core.data.dataset.BagDataset` answers from its index
    (``mean_gnss_step_c``, no image decoding); a cached dataset from its samples' GNSS speed,
    ``stamps_ns`` and ``fwd_c``. None when no sample has a GNSS speed at both ends of ``[k-1, k]``.
    """
    direct = getattr(dataset, "mean_gnss_step_c", None)
    if callable(direct):
        step = direct()
        return None if step is None else torch.as_tensor(step, dtype=torch.float32)
    items = getattr(dataset, "items", None)
    if not isinstance(items, list):
        return None
    total, count = torch.zeros(3, dtype=torch.float64), 0
    for item in items[:max_items]:
        if not isinstance(item, Sample) or item.gnss is None:
            return None
        speed = item.gnss.speed[:2].double()
        if not bool(torch.isfinite(speed).all()):
            continue
        dt = 1e-9 * float(item.stamps_ns[1] - item.stamps_ns[0])
        total += float(speed.mean()) * dt * torch.nn.functional.normalize(item.fwd_c.double(), dim=0)
        count += 1
    return (total / count).float() if count else None
