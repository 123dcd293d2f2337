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

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from dynadepth_core.ekf import EkfConfig, fuse_interval
from dynadepth_core.geometry.so3 import make_transform, so3_exp, transform_inverse
from dynadepth_core.geometry.warp import inverse_warp
from dynadepth_core.imu.motion import camera_centric_motion
from dynadepth_core.imu.preintegration import Preintegration
from dynadepth_core.imu.types import ImuInterval, ImuNoise
from dynadepth_core.losses import LossWeights, consistency_term, edge_aware_smoothness, photometric_term, vg_loss
from dynadepth_core.losses.photometric import photometric_error
from dynadepth_core.nets.model import DynaDepthModel
from dynadepth_core.nets.pose_net import PoseOutput
from dynadepth_core.training.errors import TrainingError


@dataclass(frozen=True)
class StepOptions:
    """What a step computes (the paper's Table 3 ablation switches and the v/g sources).

    imu_photo, consistency, vg, use_ekf: the L_photo^IMU / L_photo^cons / L_vg terms and EKF fusion.
    velocity_source: ``net`` (M_v, paper) or ``gt_odom`` (the bag's GNSS/INS velocity).
    gravity_source: ``net`` (M_g, paper) or ``gt_odom`` (the bag's INS attitude).
    automask: monodepth2 auto-masking. ekf_dtype: dtype the filter runs in. error_fn: the
    photometric error (:func:`photometric_error` or a ``torch.compile`` of it).
    """

    weights: LossWeights = field(default_factory=LossWeights)
    imu_photo: bool = True
    consistency: bool = True
    vg: bool = True
    use_ekf: bool = True
    velocity_source: str = "net"
    gravity_source: str = "net"
    automask: bool = True
    ekf: EkfConfig = field(default_factory=lambda: EkfConfig(check_finite=False))
    ekf_dtype: torch.dtype = torch.float32
    error_fn: Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor] = photometric_error

    @property
    def uses_imu(self) -> bool:
        """True if any IMU-based term needs the IMU ego-motion."""
        return self.imu_photo or self.consistency

    @property
    def needs_vg_nets(self) -> bool:
        """True if v or g is predicted by the networks."""
        return self.uses_imu and ("net" in (self.velocity_source, self.gravity_source))


@dataclass
class NetOutputs:
    """Network outputs of one step (see :class:`TrainForward`)."""

    disps: dict[int, torch.Tensor]
    pose_prev: PoseOutput
    pose_next: PoseOutput
    vg_prev: tuple[torch.Tensor, torch.Tensor] | None
    vg_next: tuple[torch.Tensor, torch.Tensor] | None


class TrainForward(nn.Module):
    """Everything a step asks of the networks in one ``forward`` (the module DDP wraps)."""

    def __init__(self, model: DynaDepthModel, need_vg: bool) -> None:
        super().__init__()
        self.model = model
        self.need_vg = need_vg

    def forward(self, net_images: torch.Tensor) -> NetOutputs:
        """net_images (B, 3, 3, H, W), frames k-1, k, k+1 (augmented) -> :class:`NetOutputs`."""
        m = self.model
        i_km1, i_k, i_k1 = net_images[:, 0], net_images[:, 1], net_images[:, 2]
        disps = m.depth_net(i_k)
        pose_prev, raw_prev = m.pose_with_vg(i_km1, i_k)
        pose_next, raw_next = m.pose_with_vg(i_k, i_k1)
        vg_prev = vg_next = None
        if self.need_vg and m.cfg.vg_net != "none":
            vg_prev = m.velocity_gravity(i_km1, i_k, raw_prev)
            vg_next = m.velocity_gravity(i_k, i_k1, raw_next)
        return NetOutputs(disps, pose_prev, pose_next, vg_prev, vg_next)


def pose_to_transform(pose: PoseOutput) -> torch.Tensor:
    """Axis-angle + translation (B,3)+(B,3) -> (B,4,4)."""
    return make_transform(so3_exp(pose.phi), pose.trans)


def interval_from_batch(batch: dict[str, torch.Tensor], which: str) -> ImuInterval:
    """``imu_prev_*`` / ``imu_next_*`` batch entries -> :class:`ImuInterval` (B, N)."""
    return ImuInterval(
        batch[f"imu_{which}_stamps_ns"],
        batch[f"imu_{which}_gyro"],
        batch[f"imu_{which}_accel"],
        batch[f"imu_{which}_mask"],
    )


def cached_preintegration(batch: dict[str, torch.Tensor], which: str) -> Preintegration:
    """The dataset's cached preintegration (``pre_prev_*`` / ``pre_next_*``) as a :class:`Preintegration`.

    Only ``delta_R``, ``alpha``, ``beta`` and ``dt`` are cached; covariance and bias Jacobians are
    zero here (used only for the IMU-only motion of Eq. 4-5, which does not need them).
    """
    dR = batch[f"pre_{which}_delta_R"]
    z33 = torch.zeros_like(dR)
    z3 = torch.zeros_like(batch[f"pre_{which}_alpha"])
    cov = torch.zeros(*dR.shape[:-2], 9, 9, dtype=dR.dtype, device=dR.device)
    return Preintegration(
        dR,
        batch[f"pre_{which}_alpha"],
        batch[f"pre_{which}_beta"],
        batch[f"pre_{which}_dt"],
        cov,
        z33,
        z33,
        z33,
        z33,
        z33,
        z3,
        z3,
    )


def gt_vg_prev(batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """v, g at k-1 in c_k-1 from the ground truth at k and the IMU over [k-1, k].

    In c_k-1 axes the IMU velocity obeys ``v_k = v_km1 + R_cb beta - g dt`` (specific force, g up:
    the velocity part of paper Eq. 5), and ``g_ckm1 = R_ckm1_ck g_ck`` with
    ``R_ckm1_ck = R_cb delta_R R_bc``. So ``v_km1 = R_ckm1_ck v_ck - R_cb beta + g_ckm1 dt``.
    """
    T_cb = batch["T_cb"]
    R_cb = T_cb[..., :3, :3]
    dR = batch["pre_prev_delta_R"].to(R_cb)
    R_ckm1_ck = R_cb @ dR @ R_cb.transpose(-1, -2)
    g_ckm1 = (R_ckm1_ck @ batch["gt_g_ck"].to(R_cb)[..., None])[..., 0]
    v_k_in_km1 = (R_ckm1_ck @ batch["gt_v_ck"].to(R_cb)[..., None])[..., 0]
    beta_c = (R_cb @ batch["pre_prev_beta"].to(R_cb)[..., None])[..., 0]
    dt = batch["pre_prev_dt"].to(R_cb)[..., None]
    return v_k_in_km1 - beta_c + g_ckm1 * dt, g_ckm1


def _select_vg(
    opts: StepOptions, batch: dict[str, torch.Tensor], net_vg: tuple[torch.Tensor, torch.Tensor] | None, which: str
) -> tuple[torch.Tensor, torch.Tensor]:
    gt: tuple[torch.Tensor, torch.Tensor] | None = None
    if "gt_odom" in (opts.velocity_source, opts.gravity_source):
        if "gt_v_ck" not in batch or "gt_g_ck" not in batch:
            raise TrainingError(
                "velocity_source/gravity_source 'gt_odom' needs ground-truth odometry in the bags "
                "(gt_v_ck, gt_g_ck); use 'net' or record the GNSS/INS odometry topic"
            )
        gt = (batch["gt_v_ck"], batch["gt_g_ck"]) if which == "next" else gt_vg_prev(batch)
        if not (torch.isfinite(gt[0]).all() and torch.isfinite(gt[1]).all()):
            raise TrainingError("ground-truth velocity/gravity contains NaN: these bags lack odometry; use 'net'")
    if "net" in (opts.velocity_source, opts.gravity_source) and net_vg is None:
        raise TrainingError("velocity/gravity source 'net' needs a model with vg_net 'shared' or 'separate'")
    v = net_vg[0] if opts.velocity_source == "net" and net_vg is not None else gt[0] if gt is not None else None
    g = net_vg[1] if opts.gravity_source == "net" and net_vg is not None else gt[1] if gt is not None else None
    assert v is not None and g is not None
    return v.float(), g.float()


@dataclass
class ImuMotions:
    """IMU-based ego-motion of both pairs (fused if the EKF is on) and filter statistics."""

    T_ckm1_ck: torch.Tensor
    T_ck_ck1: torch.Tensor
    gain_norm: torch.Tensor | None
    v_prev: torch.Tensor
    v_next: torch.Tensor
    g_prev: torch.Tensor
    g_next: torch.Tensor


def imu_motions(opts: StepOptions, batch: dict[str, torch.Tensor], out: NetOutputs, noise: ImuNoise) -> ImuMotions:
    """Paper Eq. 4-5 per pair, EKF-fused with the pose net (Sec. 3.2) when ``opts.use_ekf``."""
    T_cb = batch["T_cb"].float()
    result: list[torch.Tensor] = []
    gains: list[torch.Tensor] = []
    vgs: list[tuple[torch.Tensor, torch.Tensor]] = []
    for which, pose, net_vg in (("prev", out.pose_prev, out.vg_prev), ("next", out.pose_next, out.vg_next)):
        v, g = _select_vg(opts, batch, net_vg, which)
        vgs.append((v, g))
        if opts.use_ekf:
            dt = opts.ekf_dtype
            fused = fuse_interval(
                interval_from_batch(batch, which).to(dtype=dt),
                T_cb.to(dt),
                v.to(dt),
                g.to(dt),
                pose.phi.to(dt),
                pose.trans.to(dt),
                pose.cov.to(dt),
                noise,
                config=opts.ekf,
            )
            result.append(fused.T_ck_ck1.float())
            gains.append(fused.gain_norm.float())
        else:
            result.append(camera_centric_motion(cached_preintegration(batch, which), T_cb, v, g).float())
    gain = torch.cat(gains).mean().detach() if gains else None
    return ImuMotions(result[0], result[1], gain, vgs[0][0], vgs[1][0], vgs[0][1], vgs[1][1])


def compute_losses(
    opts: StepOptions,
    model: DynaDepthModel,
    batch: dict[str, torch.Tensor],
    out: NetOutputs,
    noise: ImuNoise,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's total loss for one batch, and scalars to log. Runs in float32 (outside autocast)."""
    images = batch["images"].float()
    K = batch["K"].float()
    i_km1, i_k, i_k1 = images[:, 0], images[:, 1], images[:, 2]
    h, w = i_k.shape[-2:]
    w8 = opts.weights
    T_vis = [pose_to_transform(out.pose_prev), transform_inverse(pose_to_transform(out.pose_next))]
    motions = imu_motions(opts, batch, out, noise) if opts.uses_imu else None
    T_imu = [motions.T_ckm1_ck, transform_inverse(motions.T_ck_ck1)] if motions is not None else []
    sources = [i_km1, i_k1]
    identity = [opts.error_fn(s, i_k, w8.ssim_alpha) for s in sources] if opts.automask else None

    zero = i_k.new_zeros(())
    terms = {"vis": zero, "imu": zero, "cons": zero, "smooth": zero}
    for s, disp in out.disps.items():
        disp = disp.float()
        disp_full = (
            disp if disp.shape[-2:] == (h, w) else F.interpolate(disp, (h, w), mode="bilinear", align_corners=False)
        )
        depth = model.disp_to_depth(disp_full)
        vis = [inverse_warp(src, depth, T, K) for src, T in zip(sources, T_vis)]
        l_vis, _ = photometric_term(
            i_k, [a for a, _ in vis], [b for _, b in vis], identity, w8.ssim_alpha, opts.error_fn
        )
        terms["vis"] = terms["vis"] + l_vis
        if T_imu:
            imu = [inverse_warp(src, depth, T, K) for src, T in zip(sources, T_imu)]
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
    n = float(len(out.disps))
    terms = {k: v / n for k, v in terms.items()}
    total = terms["vis"] + w8.smoothness * terms["smooth"]
    if opts.imu_photo:
        total = total + w8.imu_photo * terms["imu"]
    if opts.consistency:
        total = total + w8.consistency * terms["cons"]
    terms["vg"] = zero
    if opts.vg and out.vg_prev is not None and out.vg_next is not None and opts.needs_vg_nets:
        speed = batch.get("speed")
        sp_prev = speed[:, 0].float() if speed is not None else None
        sp_next = speed[:, 1].float() if speed is not None else None
        terms["vg"] = 0.5 * (vg_loss(*out.vg_prev, sp_prev) + vg_loss(*out.vg_next, sp_next))
        total = total + w8.vg * terms["vg"]

    logs = {f"loss_{k}": float(v.detach()) for k, v in terms.items()}
    logs["loss"] = float(total.detach())
    covs = torch.stack(
        [torch.diagonal(out.pose_prev.cov, dim1=-2, dim2=-1), torch.diagonal(out.pose_next.cov, dim1=-2, dim2=-1)]
    ).detach()
    logs["ego_var_rot"] = float(covs[..., :3].mean())
    logs["ego_var_trans"] = float(covs[..., 3:].mean())
    logs["pose_trans_norm"] = float(out.pose_next.trans.detach().norm(dim=1).mean())
    if motions is not None:
        logs["imu_trans_norm"] = float(motions.T_ck_ck1[:, :3, 3].detach().norm(dim=1).mean())
        if motions.gain_norm is not None:
            logs["ekf_gain"] = float(motions.gain_norm)
        logs["speed_pred"] = float(motions.v_next.detach().norm(dim=1).mean())
        logs["gravity_pred"] = float(motions.g_next.detach().norm(dim=1).mean())
    return total, logs
