"""One DynaDepth training step's maths: network forward, ego-motions, warps and the total loss.

The trainer orchestrates; this module reads like the paper (Sec. 3 and the total loss):

1. nets (:class:`TrainForward`, the module DDP wraps): multi-scale disparity of frame k, pose-net
   ``T_ckm1_ck`` from (k-1, k) and ``T_ck_ck1`` from (k, k+1) with covariances, and v/g when the
   nets supply them;
2. IMU ego-motion per pair (paper Eq. 4-5) from the cached preintegration, optionally fused with the
   pose net in the camera-centric EKF (Sec. 3.2) -> ``T_hat``;
3. per decoder scale s (disparity upsampled to full resolution, as monodepth2): L_photo^vis with the
   pose-net motion, L_photo^IMU with ``T_hat`` (Eq. 6), L_photo^cons between both warps (Eq. 8),
   edge-aware smoothness weighted 1/2^s; plus L_vg (norms of v and g).

Frames: ``images[:, 0..2]`` are k-1, k, k+1; the target is k. To reconstruct k from source j we
need ``T_cj_ck`` (points of k into j): ``T_ckm1_ck`` directly for j = k-1 and
``inverse(T_ck_ck1)`` for j = k+1 (docs/ARCHITECTURE.md, warp contract).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from dynadepth_core.data.sample import Sample, Which
from dynadepth_core.ekf import EkfConfig, fuse_interval
from dynadepth_core.ekf.config import initial_covariance
from dynadepth_core.geometry.so3 import make_transform, so3_exp, transform_inverse
from dynadepth_core.geometry.warp import inverse_warp
from dynadepth_core.imu.constant_velocity import gravity_only_interval
from dynadepth_core.imu.interval import stack_intervals
from dynadepth_core.imu.motion import camera_centric_motion
from dynadepth_core.imu.preintegration import Preintegration
from dynadepth_core.imu.types import ImuInterval, ImuNoise
from dynadepth_core.losses import (
    LossWeights,
    consistency_term,
    edge_aware_smoothness,
    geometry_consistency,
    photometric_term,
    total_loss,
    vg_loss,
)
from dynadepth_core.losses.photometric import masked_mean, photometric_error
from dynadepth_core.nets.model import DynaDepthModel
from dynadepth_core.nets.pose_net import PoseOutput
from dynadepth_core.training.errors import TrainingError
from dynadepth_core.training.velocity import (
    VELOCITY_SOURCES,
    NhcParams,
    VgPrior,
    alignment_vg,
    gnss_vehicle_vg,
    net_vg,
    oracle_vg,
    prior_covariance,
)


@dataclass(frozen=True)
class StepOptions:
    """What a step computes (the paper's Table 3 ablation switches and the v/g sources).

    imu_photo, consistency, vg, use_ekf: the L_photo^IMU / L_photo^cons / L_vg terms and EKF fusion.
    velocity_source: ``gnss``, ``imu`` or ``oracle`` (:mod:`.velocity`); gnss_velocity: ``vehicle``
    (GNSS speed along the forward axis) or ``nets`` (the paper's M_v/M_g with L_vg); nhc: the
    vehicle model's across-track noise.
    automask: monodepth2 auto-masking. ekf_dtype: dtype the filter runs in. error_fn: the
    photometric error (:func:`photometric_error`, or its compiled form with the hand-derived backward);
    warp_fn: the warp of the sources (:func:`inverse_warp`, with ``compiled=True`` or not). imu_accel: False =
    the "constant velocity" ablation (:mod:`dynadepth_core.imu.constant_velocity`). gyro_fallback:
    samples whose velocity source has no value get the gyro's rotation with the pose net's
    translation as their IMU motion (``method.align_gyro_fallback``) instead of dropping out.
    gyro_rotation: every warp takes the gyro's rotation, the pose net only the translation
    (``method.gyro_rotation``, an experiment).
    """

    weights: LossWeights = field(default_factory=LossWeights)
    imu_photo: bool = True
    consistency: bool = True
    vg: bool = True
    use_ekf: bool = True
    velocity_source: str = "gnss"
    gnss_velocity: str = "vehicle"
    nhc: NhcParams = field(default_factory=NhcParams)
    automask: bool = True
    ekf: EkfConfig = field(default_factory=lambda: EkfConfig(check_finite=False))
    ekf_dtype: torch.dtype = torch.float32
    error_fn: Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor] = photometric_error
    warp_fn: Callable[..., tuple[torch.Tensor, torch.Tensor]] = inverse_warp
    imu_accel: bool = True
    gyro_fallback: bool = False
    gyro_rotation: bool = False

    @property
    def uses_imu(self) -> bool:
        """True if any IMU-based term needs the IMU ego-motion."""
        return self.imu_photo or self.consistency

    @property
    def needs_vg_nets(self) -> bool:
        """True if v or g is predicted by the networks."""
        return self.uses_imu and self.velocity_source == "gnss" and self.gnss_velocity == "nets"


@dataclass
class NetOutputs:
    """Network outputs of one step (see :class:`TrainForward`)."""

    disps: dict[int, torch.Tensor]
    pose_prev: PoseOutput
    pose_next: PoseOutput
    vg_prev: tuple[torch.Tensor, torch.Tensor] | None
    vg_next: tuple[torch.Tensor, torch.Tensor] | None
    disps_src: tuple[torch.Tensor, torch.Tensor] | None = None  # frames k-1, k+1 at scale 0 (loss.geometry_consistency)
    disp_occ: torch.Tensor | None = None  # the target with pasted occluders, scale 0 (loss.occlusion_invariance)
    occ_mask: torch.Tensor | None = None  # (B, 1, H, W) 1 where pasted


class TrainForward(nn.Module):
    """Everything a step asks of the networks in one ``forward`` (the module DDP wraps)."""

    def __init__(self, model: DynaDepthModel, need_vg: bool, source_depth: bool = False,
                 occluded_depth: bool = False) -> None:
        super().__init__()
        self.model = model
        self.need_vg = need_vg
        self.source_depth = source_depth  # the sources' depth too (loss.geometry_consistency > 0)
        self.occluded_depth = occluded_depth  # the occluded target's depth too (loss.occlusion_invariance > 0)

    def forward(self, net_images: torch.Tensor, derotation: PoseDerotation | None = None,
                occluded: torch.Tensor | None = None) -> NetOutputs:
        """net_images (B, 3, 3, H, W), frames k-1, k, k+1 (augmented) -> :class:`NetOutputs`.
        ``derotation``: the gyro rotations a ``pose_derotate`` model needs (:func:`pose_derotation`);
        ``occluded`` (B, 3, H, W): the target with pasted occluders (``loss.occlusion_invariance``)."""
        m = self.model
        i_km1, i_k, i_k1 = net_images[:, 0], net_images[:, 1], net_images[:, 2]
        disps = m.depth_net(i_k)
        K, R_prev, R_next = derotation if derotation is not None else (None, None, None)
        pose_prev, raw_prev = m.pose_with_vg(*m.pose_pair(i_km1, i_k, K, R_prev))
        pose_next, raw_next = m.pose_with_vg(*m.pose_pair(i_k, i_k1, K, R_next))
        vg_prev = vg_next = None
        if self.need_vg and m.cfg.vg_net != "none":
            vg_prev = m.velocity_gravity(i_km1, i_k, raw_prev)
            vg_next = m.velocity_gravity(i_k, i_k1, raw_next)
        disps_src = None
        if self.source_depth:  # separate calls: the target's batch statistics stay those of the target alone
            disps_src = (m.depth_net(i_km1)[0], m.depth_net(i_k1)[0])
        disp_occ = None
        if self.occluded_depth:  # a separate call, as the sources': the target's batch statistics stay its own
            if occluded is None:
                raise TrainingError("loss.occlusion_invariance > 0: pass the occluded target "
                                    "(training.data.paste_patches)")
            disp_occ = m.depth_net(occluded)[0]
        return NetOutputs(disps, pose_prev, pose_next, vg_prev, vg_next, disps_src, disp_occ)


def pose_to_transform(pose: PoseOutput) -> torch.Tensor:
    """Axis-angle + translation (B,3)+(B,3) -> (B,4,4)."""
    return make_transform(so3_exp(pose.phi), pose.trans)


def select_vg(
    opts: StepOptions, batch: Sample, net_out: tuple[torch.Tensor, torch.Tensor] | None, which: Which
) -> VgPrior:
    """v, g and their covariances for one interval from ``opts.velocity_source`` (:mod:`.velocity`)."""
    if opts.velocity_source == "gnss":
        if opts.gnss_velocity == "nets":
            return net_vg(net_out, opts.ekf.var_vel, opts.ekf.var_grav)
        return gnss_vehicle_vg(batch, which, opts.nhc)
    if opts.velocity_source == "imu":
        return alignment_vg(batch, which)
    if opts.velocity_source == "oracle":
        return oracle_vg(batch, which, opts.ekf.var_vel, opts.ekf.var_grav)
    raise TrainingError(f"unknown velocity_source {opts.velocity_source!r}; use one of {VELOCITY_SOURCES}")


def translation_gain(cov_prior: torch.Tensor, meas_cov: torch.Tensor) -> torch.Tensor:
    """Per-axis Kalman gain on the translation, ``diag(C (C + R)^-1)`` over its 3 axes (B, 3).

    ``cov_prior`` (B, 6, 6): the IMU prior's pose covariance in measurement coordinates; ``meas_cov``
    (B, 6, 6): the pose net's. 0 = the pose net is ignored, 1 = the prior is ignored.
    """
    C = cov_prior.double()
    S = C + meas_cov.double()
    K = torch.linalg.solve(S, C).transpose(-1, -2)  # C S^-1 (both symmetric)
    return torch.diagonal(K, dim1=-2, dim2=-1)[:, 3:].to(cov_prior.dtype)


@dataclass
class ImuMotions:
    """IMU-based ego-motion of both pairs (fused if the EKF is on) and filter statistics.

    gain_trans (2B, 3) | None: per-axis Kalman gain on the translation (:func:`translation_gain`);
    valid_prev / valid_next (B,) bool: the velocity source had a value (else the IMU terms skip it).
    """

    T_ckm1_ck: torch.Tensor
    T_ck_ck1: torch.Tensor
    gain_norm: torch.Tensor | None
    v_prev: torch.Tensor
    v_next: torch.Tensor
    g_prev: torch.Tensor
    g_next: torch.Tensor
    gain_trans: torch.Tensor | None = None
    valid_prev: torch.Tensor | None = None
    valid_next: torch.Tensor | None = None


def _constant_velocity(
    interval: ImuInterval, pre: Preintegration, T_cb: torch.Tensor, g_c: torch.Tensor
) -> tuple[ImuInterval, Preintegration]:
    """The ablation without the accelerometer's motion part: gravity-only samples and preintegration."""
    R_bc = T_cb[..., :3, :3].transpose(-1, -2).to(g_c)
    g_b = (R_bc @ g_c[..., None])[..., 0]
    dt = pre.dt.to(g_b)[:, None]
    pre_cv = dataclasses.replace(pre, alpha=(0.5 * g_b * dt**2).to(pre.alpha), beta=(g_b * dt).to(pre.beta))
    return gravity_only_interval(interval, g_b), pre_cv


def gyro_rotation_c(T_cb: torch.Tensor, delta_R: torch.Tensor) -> torch.Tensor:
    """The gyro's rotation over an interval in camera axes, ``R_cb dR R_bc`` (B, 3, 3), from the
    preintegrated ``delta_R`` (B, 3, 3) and the extrinsics ``T_cb`` (B, 4, 4)."""
    R_cb = T_cb[:, :3, :3]
    return R_cb @ delta_R.to(R_cb) @ R_cb.transpose(-1, -2)


PoseDerotation = tuple[torch.Tensor, torch.Tensor, torch.Tensor]
"""(K, R_{c_k-1 c_k}, R_{c_k c_k+1}), (B, 3, 3) each: what a ``pose_derotate`` pose net needs per step."""


def pose_derotation(model: DynaDepthModel, batch: Sample) -> PoseDerotation | None:
    """The gyro's camera-axes rotations of both intervals and ``K`` for a ``pose_derotate`` model, else None."""
    if not model.cfg.pose_derotate:
        return None
    T_cb = batch.T_cb.float()
    return batch.K.float(), gyro_rotation_c(T_cb, batch.prev.delta_R), gyro_rotation_c(T_cb, batch.next.delta_R)


def imu_motions(opts: StepOptions, batch: Sample, out: NetOutputs, noise: ImuNoise) -> ImuMotions:
    """Paper Eq. 4-5 per pair, EKF-fused with the pose net (Sec. 3.2) when ``opts.use_ekf``.

    The filter starts from the velocity source's v, g *and their covariances* (:mod:`.velocity`),
    so its gain reflects how good that source really is (DESIGN.md section 6, pitfall 7).
    """
    T_cb = batch.T_cb.float()
    sides: tuple[tuple[Which, PoseOutput, tuple[torch.Tensor, torch.Tensor] | None], ...] = (
        ("prev", out.pose_prev, out.vg_prev),
        ("next", out.pose_next, out.vg_next),
    )
    priors: list[VgPrior] = []
    intervals: list[ImuInterval] = []
    pres: list[Preintegration] = []
    for which, _, net_out in sides:
        prior = select_vg(opts, batch, net_out, which)
        interval = batch.interval(which).imu()
        pre = batch.interval(which).preintegration()
        if not opts.imu_accel:
            interval, pre = _constant_velocity(interval, pre, T_cb, prior.g)
        priors.append(prior)
        intervals.append(interval)
        pres.append(pre)
    poses = [pose for _, pose, _ in sides]
    gain = gain_t = None
    if opts.use_ekf:
        # both intervals as one batch of 2B: the filter's many small operators run once, not once per interval
        # (issue #17); per item the same arithmetic (a shorter interval's padding integrates to nothing)
        dt = opts.ekf_dtype
        b = priors[0].v.shape[0]
        P0 = torch.cat([prior_covariance(initial_covariance(opts.ekf, b, dt, p.v.device), p) for p in priors])
        meas_cov = torch.cat([pose.cov for pose in poses]).to(dt)
        fused = fuse_interval(
            stack_intervals(intervals).to(dtype=dt),
            (T_cb if T_cb.dim() == 2 else torch.cat([T_cb, T_cb])).to(dt),
            torch.cat([p.v for p in priors]).to(dt),
            torch.cat([p.g for p in priors]).to(dt),
            torch.cat([pose.phi for pose in poses]).to(dt),
            torch.cat([pose.trans for pose in poses]).to(dt),
            meas_cov,
            noise,
            P0=P0,
            config=opts.ekf,
        )
        T_both = fused.T_ck_ck1.float()
        result = [T_both[:b], T_both[b:]]
        gain = fused.gain_norm.float().mean().detach()
        gain_t = translation_gain(fused.cov_pose_prior.detach(), meas_cov.detach()).float().detach()
    else:
        result = [camera_centric_motion(pre, T_cb, p.v, p.g).float() for pre, p in zip(pres, priors, strict=True)]
    if opts.gyro_fallback:
        for i, (pre, prior, pose) in enumerate(zip(pres, priors, poses, strict=True)):
            if prior.valid is not None:
                # no v/g for these samples: the gyro's rotation with the pose net's translation
                T_gyro = make_transform(gyro_rotation_c(T_cb, pre.delta_R), pose.trans.float())
                result[i] = torch.where(prior.valid[:, None, None], result[i], T_gyro)
    p, n = priors
    return ImuMotions(result[0], result[1], gain, p.v, n.v, p.g, n.g, gain_t, p.valid, n.valid)


def compute_losses(
    opts: StepOptions,
    model: DynaDepthModel,
    batch: Sample,
    out: NetOutputs,
    noise: ImuNoise,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's total loss for one batch, and scalars to log. Runs in float32 (outside autocast)."""
    images = batch.images.float()
    K = batch.K.float()
    i_km1, i_k, i_k1 = images[:, 0], images[:, 1], images[:, 2]
    h, w = i_k.shape[-2:]
    w8 = opts.weights
    if opts.gyro_rotation:  # the gyro's rotation, the pose net's translation (method.gyro_rotation)
        T_cb = batch.T_cb.float()
        sides: tuple[tuple[Which, PoseOutput], ...] = (("prev", out.pose_prev), ("next", out.pose_next))
        T_pair = [make_transform(gyro_rotation_c(T_cb, batch.interval(which).preintegration().delta_R),
                                 pose.trans.float())
                  for which, pose in sides]
    else:
        T_pair = [pose_to_transform(out.pose_prev), pose_to_transform(out.pose_next)]
    T_vis = [T_pair[0], transform_inverse(T_pair[1])]
    motions = imu_motions(opts, batch, out, noise) if opts.uses_imu else None
    T_imu = [motions.T_ckm1_ck, transform_inverse(motions.T_ck_ck1)] if motions is not None else []
    # samples whose velocity source has no value (e.g. no GNSS epoch) drop out of the IMU terms, unless
    # the gyro fallback gave them an IMU motion (imu_motions)
    imu_ok = [
        (ok if ok is not None and not opts.gyro_fallback
         else torch.ones(i_k.shape[0], dtype=torch.bool, device=i_k.device))
        .to(i_k.dtype)[:, None, None, None]
        for ok in ((motions.valid_prev, motions.valid_next) if motions is not None else (None, None))
    ]
    sources = [i_km1, i_k1]
    identity = [opts.error_fn(s, i_k, w8.ssim_alpha) for s in sources] if opts.automask else None

    focal = model.focal_factor(K, w)  # canonical -> metric depth of a focal-normalised model, else None
    zero = i_k.new_zeros(())
    terms = {"vis": zero, "imu": zero, "cons": zero, "smooth": zero}
    if w8.geometry > 0 and (out.disps_src is None or 0 not in out.disps):
        raise TrainingError("loss.geometry_consistency > 0 needs the sources' depth (TrainForward(source_depth=True)) "
                            "and the full-resolution scale 0 in model.scales")
    if w8.occlusion > 0 and (out.disp_occ is None or out.occ_mask is None or 0 not in out.disps):
        raise TrainingError("loss.occlusion_invariance > 0 needs the occluded target's depth and its mask "
                            "(TrainForward(occluded_depth=True), training.data.paste_patches) and the "
                            "full-resolution scale 0 in model.scales")
    depth_0 = zero  # the full-resolution scale's depth (L_gc, occlusion invariance)
    for s, disp in out.disps.items():
        disp = disp.float()
        disp_full = (
            disp if disp.shape[-2:] == (h, w) else F.interpolate(disp, (h, w), mode="bilinear", align_corners=False)
        )
        depth = model.disp_to_depth(disp_full, focal)
        vis = [opts.warp_fn(src, depth, T, K) for src, T in zip(sources, T_vis)]
        l_vis, _ = photometric_term(
            i_k, [a for a, _ in vis], [b for _, b in vis], identity, w8.ssim_alpha, opts.error_fn
        )
        terms["vis"] = terms["vis"] + l_vis
        if T_imu:
            imu = [opts.warp_fn(src, depth, T, K) for src, T in zip(sources, T_imu)]
            imu = [(a, b * ok) for (a, b), ok in zip(imu, imu_ok)]
            if opts.imu_photo:
                l_imu, _ = photometric_term(
                    i_k, [a for a, _ in imu], [b for _, b in imu], identity, w8.ssim_alpha, opts.error_fn
                )
                terms["imu"] = terms["imu"] + l_imu
            if opts.consistency:
                terms["cons"] = terms["cons"] + consistency_term(
                    [a for a, _ in vis],
                    [a for a, _ in imu],
                    [b for _, b in vis],
                    [b for _, b in imu],
                    w8.ssim_alpha,
                    opts.error_fn,
                )
        img_s = i_k if disp.shape[-2:] == (h, w) else F.interpolate(i_k, disp.shape[-2:], mode="area")
        terms["smooth"] = terms["smooth"] + edge_aware_smoothness(disp, img_s) / (2**s)
        if s == 0:
            depth_0 = depth
    n = float(len(out.disps))
    terms = {k: v / n for k, v in terms.items()}
    if w8.geometry > 0 and out.disps_src is not None:  # L_gc at the full-resolution scale only
        # the metric (fused / IMU) motion where a sample has one, else the pose net's: the depth level is
        # then held to the IMU's
        T_gc = ([torch.where(ok.reshape(-1, 1, 1) > 0, a, b) for a, b, ok in zip(T_imu, T_vis, imu_ok, strict=True)]
                if T_imu else T_vis)
        gc = zero
        for d_src, T in zip(out.disps_src, T_gc, strict=True):
            d_src = d_src.float()
            if d_src.shape[-2:] != (h, w):
                d_src = F.interpolate(d_src, (h, w), mode="bilinear", align_corners=False)
            gc = gc + geometry_consistency(depth_0, model.disp_to_depth(d_src, focal), T, K)
        terms["gc"] = 0.5 * gc
    if w8.occlusion > 0 and out.disp_occ is not None and out.occ_mask is not None:
        # the clean target's depth is the reference (no gradient): only the occluded pass learns
        d_occ = out.disp_occ.float()
        if d_occ.shape[-2:] != (h, w):
            d_occ = F.interpolate(d_occ, (h, w), mode="bilinear", align_corners=False)
        log_ratio = torch.log(model.disp_to_depth(d_occ, focal).clamp_min(1e-6)) - torch.log(
            depth_0.detach().clamp_min(1e-6))
        keep = 1.0 - out.occ_mask.float()
        terms["occ"] = masked_mean(log_ratio.abs() * keep, keep)
    terms["vg"] = zero
    use_vg = False
    if opts.vg and opts.needs_vg_nets and out.vg_prev is not None and out.vg_next is not None:
        use_vg = True
        speed = batch.gnss.speed if batch.gnss is not None else None
        sp_prev = speed[:, 0].float() if speed is not None else None
        sp_next = speed[:, 1].float() if speed is not None else None
        terms["vg"] = 0.5 * (vg_loss(*out.vg_prev, sp_prev) + vg_loss(*out.vg_next, sp_next))
    total = total_loss(terms, w8, opts.imu_photo, opts.consistency, use_vg)

    logs = {f"loss_{k}": float(v.detach()) for k, v in terms.items()}
    logs["loss"] = float(total.detach())
    covs = torch.stack(
        [torch.diagonal(out.pose_prev.cov, dim1=-2, dim2=-1), torch.diagonal(out.pose_next.cov, dim1=-2, dim2=-1)]
    ).detach()
    logs["ego_var_rot"] = float(covs[..., :3].mean())
    logs["ego_var_trans"] = float(covs[..., 3:].mean())
    for i, name in enumerate(("rx", "ry", "rz", "tx", "ty", "tz")):
        logs[f"ego_var_{name}"] = float(covs[..., i].mean())
    logs["pose_trans_norm"] = float(out.pose_next.trans.detach().norm(dim=1).mean())
    if motions is not None:
        logs["imu_trans_norm"] = float(motions.T_ck_ck1[:, :3, 3].detach().norm(dim=1).mean())
        if motions.gain_norm is not None:
            logs["ekf_gain"] = float(motions.gain_norm)
        if motions.gain_trans is not None:
            for axis, g in zip("xyz", motions.gain_trans.mean(0).tolist()):
                logs[f"ekf_gain_t{axis}"] = g
            logs["ekf_gain_trans"] = float(motions.gain_trans.mean())
        if motions.valid_next is not None:
            logs["vg_valid"] = float(motions.valid_next.float().mean())
        logs["speed_pred"] = float(motions.v_next.detach().norm(dim=1).mean())
        logs["gravity_pred"] = float(motions.g_next.detach().norm(dim=1).mean())
    return total, logs
