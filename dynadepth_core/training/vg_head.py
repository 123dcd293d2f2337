"""Fit a shared velocity/gravity head on a trained model's frozen pose encoder (post-hoc, supervised).

A model trained with ``velocity_source/gravity_source: gt_odom`` has no v/g nets (the odometry gave
v and g during training). The node still needs v and g in c_k to start its filter while moving.
This module adds the ``shared`` v/g head (two 3-output heads on the pose encoder, ``nets.pose_net``)
and fits only that head, with everything else frozen, by L1 on the odometry's velocity and gravity
*vectors* in c_k (``gt_v_ck``, ``gt_g_ck``; for the pair (k-1, k) ``step.gt_vg_prev``).

This is a deviation from the paper, where M_v and M_g are trained jointly, supervised only by L_vg
on the norms; it is documented in docs/TRAINING.md. Depth and pose outputs are unchanged.

    python -m dynadepth_core.training.vg_head CKPT OUT_CKPT --bag BAG... [--val-bag BAG] [--steps 400]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from dynadepth_core.nets.model import DynaDepthModel, ModelConfig, build_model
from dynadepth_core.training.checkpoint import model_from_checkpoint_dict, read_checkpoint, save_checkpoint
from dynadepth_core.training.data import CachedDataset, ResumableBatches, collate, open_bag_dataset
from dynadepth_core.training.step import gt_vg_prev


def with_shared_vg_head(model: DynaDepthModel) -> DynaDepthModel:
    """A copy of ``model`` with ``vg_net='shared'`` (new head randomly initialised, rest copied)."""
    cfg = ModelConfig.from_dict({**model.cfg.to_dict(), "vg_net": "shared"})
    out = build_model(cfg)
    missing, unexpected = out.load_state_dict(model.state_dict(), strict=False)
    assert not unexpected and all(k.startswith("pose_net.vg_decoder.") for k in missing), (missing, unexpected)
    return out


def _pairs(
    model: DynaDepthModel, batch: dict[str, torch.Tensor]
) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]:
    """(v_pred, g_pred, v_gt, g_gt) for the pairs (k-1, k) and (k, k+1) of a batch."""
    img = batch["images"]
    v_km1, g_km1 = gt_vg_prev(batch)
    out = []
    for a, b, v_gt, g_gt in ((0, 1, v_km1, g_km1), (1, 2, batch["gt_v_ck"], batch["gt_g_ck"])):
        with torch.no_grad():
            feat = model.pose_net.encoder(torch.cat([img[:, a], img[:, b]], dim=1))[-1]
        head = model.pose_net.vg_decoder
        assert head is not None
        v, g = model.vg_from_raw(head(feat).float())
        out.append((v, g, v_gt.float(), g_gt.float()))
    return out


@torch.no_grad()
def vg_errors(model: DynaDepthModel, dataset: Dataset, max_samples: int = 64) -> dict[str, float]:
    """Mean |v - v_gt| [m/s], mean | |v| - |v_gt| | [m/s] and mean gravity angle error [deg]."""
    model.eval()
    n = min(len(dataset), max_samples)  # type: ignore[arg-type]
    ev, es, eg = [], [], []
    for start in range(0, n, 8):
        batch = collate([dataset[i] for i in range(start, min(n, start + 8))])
        for v, g, v_gt, g_gt in _pairs(model, batch):
            ev.append((v - v_gt).norm(dim=1))
            es.append((v.norm(dim=1) - v_gt.norm(dim=1)).abs())
            cos = (g * g_gt).sum(1) / (g.norm(dim=1) * g_gt.norm(dim=1)).clamp_min(1e-9)
            eg.append(torch.rad2deg(torch.acos(cos.clamp(-1, 1))))
    if not ev:
        return {"v_err_m_s": math.nan, "speed_err_m_s": math.nan, "g_angle_err_deg": math.nan}
    return {
        "v_err_m_s": float(torch.cat(ev).mean()),
        "speed_err_m_s": float(torch.cat(es).mean()),
        "g_angle_err_deg": float(torch.cat(eg).mean()),
    }


def fit_shared_vg_head(
    model: DynaDepthModel,
    dataset: Dataset,
    steps: int = 400,
    batch_size: int = 8,
    lr: float = 1e-3,
    seed: int = 0,
    show_progress: bool = True,
) -> DynaDepthModel:
    """Return a copy of ``model`` with a fitted shared v/g head (everything else frozen, BN in eval)."""
    torch.manual_seed(seed)
    out = with_shared_vg_head(model)
    out.eval()  # frozen BatchNorm statistics; the head has no BN
    head = out.pose_net.vg_decoder
    assert head is not None
    for p in out.parameters():
        p.requires_grad_(False)
    for p in head.parameters():
        p.requires_grad_(True)
    opt = torch.optim.Adam(head.parameters(), lr=lr)
    batches = ResumableBatches(dataset, batch_size, seed).iterate(0)
    bar = tqdm(range(steps), desc="fit v/g head", disable=not show_progress, mininterval=5.0)
    for i in bar:
        for group in opt.param_groups:
            group["lr"] = lr * (0.1 if i >= 0.8 * steps else 1.0)
        _, batch = next(batches)
        loss = sum(((v - vt).abs().mean() + (g - gt).abs().mean()) for v, g, vt, gt in _pairs(out, batch))
        opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[union-attr]
        opt.step()
        bar.set_postfix(loss=f"{float(loss):.3f}", refresh=False)
    for p in out.parameters():
        p.requires_grad_(True)
    return out


def main() -> None:
    """Command-line entry (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--bag", nargs="+", required=True)
    parser.add_argument("--val-bag", nargs="*", default=[])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    ckpt = read_checkpoint(args.checkpoint)
    model, cfg = model_from_checkpoint_dict(ckpt, str(args.checkpoint))
    train = CachedDataset(open_bag_dataset(args.bag, cfg.height, cfg.width), drop=("gt_depth",))
    fitted = fit_shared_vg_head(model, train, args.steps)
    meta: dict[str, Any] = dict(ckpt.get("meta", {}))
    meta["vg_head"] = {
        "fit": "post-hoc, supervised L1 on odometry v and g vectors, rest frozen",
        "steps": args.steps,
        "bags": list(args.bag),
    }
    if args.val_bag:
        val = CachedDataset(open_bag_dataset(args.val_bag, cfg.height, cfg.width), drop=("gt_depth",))
        meta["vg_head"]["val"] = vg_errors(fitted, val)
        print("validation:", meta["vg_head"]["val"])
    save_checkpoint(args.out, fitted, ckpt.get("train_config", {}), meta)


if __name__ == "__main__":
    main()
