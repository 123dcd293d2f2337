"""Validation during training: metric (unscaled) AbsRel and the per-image scale ratio on GT depth.

The scale ratio of an image is ``median(gt) / median(pred)`` over valid pixels (the factor that
median scaling would apply, paper Table 1's "Scale"); a metric model has mean ~1 and a small std.
Predictions are capped to [min_depth, 80 m] and GT is valid where finite and in (1e-3, 80] m, as in
the evaluation (DESIGN.md section 5). The full evaluation is ``dynadepth eval``.
"""

from __future__ import annotations

import math

import torch
from torch.utils.data import Dataset

from dynadepth_core.data.sample import Sample, collate
from dynadepth_core.nets.model import DynaDepthModel

EVAL_MAX_DEPTH = 80.0


@torch.no_grad()
def validate_depth(
    model: DynaDepthModel, dataset: Dataset[Sample], device: torch.device, max_samples: int = 64, batch_size: int = 8
) -> dict[str, float]:
    """-> ``{val_abs_rel, val_scale_mean, val_scale_std, val_samples, val_depth_at_max}`` (NaN if no
    sample has GT). ``val_depth_at_max``: the share of predicted pixels at ``max_depth`` (>= 99 %
    of it), ~1 when the depth head has saturated (:data:`SATURATED_SHARE`)."""
    was_training = model.training
    model.eval()
    n = min(len(dataset), max_samples)  # type: ignore[arg-type]
    # evenly spread over the set, so short validation runs still see all drives
    idx = [round(i * (len(dataset) - 1) / max(1, n - 1)) for i in range(n)] if n else []  # type: ignore[arg-type]
    abs_rel: list[float] = []
    ratios: list[float] = []
    at_max, pixels = 0, 0
    for start in range(0, len(idx), batch_size):
        batch = collate([dataset[i] for i in idx[start : start + batch_size]])
        if batch.gt is None or batch.gt.depth is None:
            break
        img = batch.images[:, 1].to(device)
        K = batch.K.to(device)
        raw = model.predict_depth(img, K).float().cpu()
        focal = model.focal_factor(K, img.shape[-1])  # saturation is of the head, in canonical depth
        canonical = raw if focal is None else raw / focal.cpu()
        at_max += int((canonical >= 0.99 * model.cfg.max_depth).sum())
        pixels += raw.numel()
        pred = raw.clamp(model.cfg.min_depth, EVAL_MAX_DEPTH)
        gt = batch.gt.depth.float()
        for p, g in zip(pred, gt):
            m = torch.isfinite(g) & (g > 1e-3) & (g <= EVAL_MAX_DEPTH)
            if int(m.sum()) < 10:
                continue
            pv, gv = p[m], g[m]
            abs_rel.append(float(((pv - gv).abs() / gv).mean()))
            ratios.append(float(gv.median() / pv.median()))
    if was_training:
        model.train()
    if not abs_rel:
        nan = math.nan
        return {"val_abs_rel": nan, "val_scale_mean": nan, "val_scale_std": nan, "val_samples": 0.0,
                "val_depth_at_max": at_max / pixels if pixels else nan}
    r = torch.tensor(ratios)
    return {
        "val_abs_rel": float(sum(abs_rel) / len(abs_rel)),
        "val_scale_mean": float(r.mean()),
        "val_scale_std": float(r.std(unbiased=False)),
        "val_samples": float(len(abs_rel)),
        "val_depth_at_max": at_max / pixels,
    }


# A depth head whose sigmoid sits at its bound everywhere gets no gradient back: a collapsed run. On
# the 2026-12-21 imu drone run that collapsed the share was 1.00; on the healthy run 0.02 (sky).
SATURATED_SHARE = 0.9


def saturation_message(step: int, share: float, max_depth: float) -> str | None:
    """The warning for a validation whose depth sits at ``max_depth``, or None when it does not."""
    if not share > SATURATED_SHARE:
        return None
    return (f"step {step}: the depth net predicts max_depth ({max_depth:g} m) on {100 * share:.0f} % of the "
            "validation pixels: its output has saturated and gets no gradient, so this run will not recover. "
            "Usual cause: a scale target far from the current depth (velocity_source imu: the first alignment "
            "too early, raise method.align_start; or a too high optim.lr). Start the run again with that changed.")
