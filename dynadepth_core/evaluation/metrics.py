"""Depth metrics of the paper (Tables 1-4), per image, median-scaled and metric.

The seven numbers are the standard ones of Eigen et al. (NeurIPS 2014) as used by monodepth2
(Godard et al., ICCV 2019) and DynaDepth (Sec. 4): AbsRel, SqRel, RMSE, RMSE_log and the
accuracies delta < 1.25, 1.25^2, 1.25^3 (``a1, a2, a3``). They are computed per image over the
valid ground-truth pixels and then averaged over images (monodepth2's protocol).

Two modes are kept side by side:

* **median-scaled** (paper Table 1): the prediction of each image is multiplied by
  ``median(gt) / median(pred)`` over its valid pixels before the errors are taken;
* **metric** (paper Table 2, "unscaled"): the prediction is used as it is. There is no hidden
  factor here (DESIGN.md pitfall 4: the original code forgot a 5.4 "virtual baseline" factor);
  a perfect prediction scores AbsRel = 0 in this mode.

The per-image ratio ``median(gt) / median(pred)`` is the paper's "Scale" column; a metric model
has a ratio near 1 with a small spread over images (paper Fig. 1b).

Valid pixels: finite ground truth with ``min_depth < gt < max_depth`` (defaults 1e-3 m and 80 m,
monodepth2's Eigen protocol), optionally inside the Garg crop (Garg et al., ECCV 2016). Before the
errors the (scaled) prediction is clipped to ``[min_depth, max_depth]`` as monodepth2 does.
All arithmetic is float64 numpy.

Pose metrics (RPE, ATE, NEES) live in :mod:`dynadepth_core.evaluation.pose_metrics` and are
re-exported here for the contract in docs/ARCHITECTURE.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.pose_metrics import (
    ate,
    nees,
    nees_summary,
    rpe,
)

__all__ = [
    "DEPTH_KEYS",
    "DepthAccumulator",
    "ate",
    "depth_metrics",
    "evaluation_mask",
    "garg_crop_mask",
    "median_scale",
    "nees",
    "nees_summary",
    "rpe",
    "to_numpy",
]

DEPTH_KEYS: tuple[str, ...] = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
"""The seven depth metrics, in the order of the paper's tables."""

# Garg et al.'s crop as fractions of (height, width): rows [top, bottom), columns [left, right).
# Same constants as monodepth2's evaluate_depth.py (defined there for 375x1242 KITTI images).
GARG_CROP_FRACTIONS: tuple[float, float, float, float] = (0.40810811, 0.99189189, 0.03594771, 0.96405229)

DEFAULT_MIN_DEPTH_M = 1e-3
DEFAULT_MAX_DEPTH_M = 80.0


def to_numpy(x: Any) -> np.ndarray:
    """A float64 numpy copy of a numpy array or torch tensor (any device)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _as_image(x: Any, name: str) -> np.ndarray:
    arr = to_numpy(x)
    while arr.ndim > 2 and arr.shape[0] == 1:  # (1, H, W) or (1, 1, H, W)
        arr = arr[0]
    if arr.ndim != 2:
        raise EvaluationError(f"{name} must be one depth image (H, W) (or (1, H, W)), got shape {arr.shape}")
    return arr


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """Boolean (H, W) mask of Garg's crop (rows 40.8%..99.2%, columns 3.6%..96.4%)."""
    if height <= 0 or width <= 0:
        raise EvaluationError(f"image size must be positive, got {height}x{width}")
    top, bottom, left, right = GARG_CROP_FRACTIONS
    mask = np.zeros((height, width), dtype=bool)
    mask[int(top * height) : int(bottom * height), int(left * width) : int(right * width)] = True
    return mask


def evaluation_mask(
    gt: Any,
    min_depth: float = DEFAULT_MIN_DEPTH_M,
    max_depth: float = DEFAULT_MAX_DEPTH_M,
    crop: str = "garg",
) -> np.ndarray:
    """Valid ground-truth pixels (H, W) bool: finite, ``min_depth < gt < max_depth``, in the crop.

    ``crop`` is ``"garg"`` or ``"none"``.
    """
    gt_m = _as_image(gt, "gt")
    if not 0.0 <= min_depth < max_depth:
        raise EvaluationError(f"need 0 <= min_depth < max_depth, got {min_depth} and {max_depth}")
    with np.errstate(invalid="ignore"):
        mask = np.isfinite(gt_m) & (gt_m > min_depth) & (gt_m < max_depth)
    if crop == "garg":
        mask &= garg_crop_mask(*gt_m.shape)
    elif crop != "none":
        raise EvaluationError(f"unknown crop {crop!r}: use 'garg' or 'none'")
    return mask


def median_scale(pred: Any, gt: Any, mask: Any | None = None) -> float:
    """The per-image scale ratio ``median(gt) / median(pred)`` over the valid pixels.

    pred, gt: (H, W) metres; mask: (H, W) bool (default: finite, positive gt and pred).
    A metric prediction gives about 1; a prediction twice too far gives 0.5.
    """
    pred_m, gt_m = _as_image(pred, "pred"), _as_image(gt, "gt")
    if pred_m.shape != gt_m.shape:
        raise EvaluationError(f"pred {pred_m.shape} and gt {gt_m.shape} differ in shape: resize pred to gt first")
    valid = np.isfinite(gt_m) & (gt_m > 0) if mask is None else np.asarray(mask, dtype=bool)
    valid = valid & np.isfinite(pred_m) & (pred_m > 0)
    if not valid.any():
        raise EvaluationError("no valid pixel to take the median scale over (check the gt depth range and the crop)")
    return float(np.median(gt_m[valid]) / np.median(pred_m[valid]))


def _errors(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """The seven metrics of matched 1-D arrays (both > 0)."""
    thresh = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    log_diff = np.log(gt) - np.log(pred)
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean(log_diff**2))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25**2)),
        "a3": float(np.mean(thresh < 1.25**3)),
    }


def depth_metrics(
    pred: Any,
    gt: Any,
    mask: Any | None = None,
    median_scaling: bool = False,
    min_depth: float = DEFAULT_MIN_DEPTH_M,
    max_depth: float = DEFAULT_MAX_DEPTH_M,
) -> dict[str, float]:
    """The seven depth metrics of one image (paper Tables 1-2).

    pred, gt: (H, W) or (1, H, W) depth in metres (NaN allowed in gt); mask: (H, W) bool of the
    pixels to score (default :func:`evaluation_mask` without crop). With ``median_scaling`` the
    prediction is first multiplied by :func:`median_scale`; without it nothing rescales it. The
    prediction is clipped to ``[min_depth, max_depth]`` before the errors (monodepth2).
    Returns ``{abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3, scale_ratio, valid_pixels}``;
    ``scale_ratio`` is ``median(gt)/median(pred)`` (before any scaling) in both modes.
    """
    pred_m, gt_m = _as_image(pred, "pred"), _as_image(gt, "gt")
    if pred_m.shape != gt_m.shape:
        raise EvaluationError(f"pred {pred_m.shape} and gt {gt_m.shape} differ in shape: resize pred to gt first")
    if mask is None:
        valid = evaluation_mask(gt_m, min_depth, max_depth, crop="none")
    else:
        valid = np.asarray(to_numpy(mask), dtype=bool).reshape(gt_m.shape)
        valid = valid & np.isfinite(gt_m) & (np.nan_to_num(gt_m) > 0)
    valid = valid & np.isfinite(pred_m)
    if not valid.any():
        raise EvaluationError("no valid ground-truth pixel in this image (check --max-depth, --crop and the gt topic)")
    p, g = pred_m[valid], gt_m[valid]
    ratio = float(np.median(g) / np.median(p)) if np.median(p) > 0 else float("nan")
    if median_scaling:
        if not np.isfinite(ratio):
            raise EvaluationError("median prediction is not positive: the network output is broken")
        p = p * ratio
    p = np.clip(p, min_depth, max_depth)
    out = _errors(p, g)
    out["scale_ratio"] = ratio
    out["valid_pixels"] = float(valid.sum())
    return out


@dataclass
class DepthAccumulator:
    """Per-image metrics accumulated over a sequence and averaged over images (monodepth2).

    ``add(pred, gt)`` scores one image in both modes; :meth:`summary` returns the contract block
    ``{"median_scaled": {...}, "metric": {...}, "scale_ratio": {"mean", "std", "median", ...}}``.
    Images without any valid pixel are counted in ``skipped`` and left out of the means.
    """

    min_depth: float = DEFAULT_MIN_DEPTH_M
    max_depth: float = DEFAULT_MAX_DEPTH_M
    crop: str = "garg"
    median_scaled: list[dict[str, float]] = field(default_factory=list)
    metric: list[dict[str, float]] = field(default_factory=list)
    ratios: list[float] = field(default_factory=list)
    skipped: int = 0

    def add(self, pred: Any, gt: Any) -> dict[str, float] | None:
        """Score one image; pred (H, W) metres at the gt resolution. Returns its metric-mode row."""
        gt_m = _as_image(gt, "gt")
        mask = evaluation_mask(gt_m, self.min_depth, self.max_depth, self.crop)
        pred_m = _as_image(pred, "pred")
        if not (mask & np.isfinite(pred_m)).any():
            self.skipped += 1
            return None
        scaled = depth_metrics(pred_m, gt_m, mask, True, self.min_depth, self.max_depth)
        metric = depth_metrics(pred_m, gt_m, mask, False, self.min_depth, self.max_depth)
        self.median_scaled.append(scaled)
        self.metric.append(metric)
        self.ratios.append(metric["scale_ratio"])
        return metric

    @property
    def count(self) -> int:
        """Number of images scored."""
        return len(self.metric)

    def summary(self) -> dict[str, Any]:
        """Means over images of both modes and the scale-ratio statistics (paper 'Scale' column)."""
        if not self.metric:
            raise EvaluationError(
                f"no image had valid ground-truth depth ({self.skipped} skipped): check the gt topic, "
                f"--max-depth {self.max_depth} and --crop {self.crop}"
            )

        def mean_rows(rows: list[dict[str, float]]) -> dict[str, float]:
            return {key: float(np.mean([row[key] for row in rows])) for key in DEPTH_KEYS}

        ratios = np.asarray(self.ratios, dtype=np.float64)
        return {
            "median_scaled": mean_rows(self.median_scaled),
            "metric": mean_rows(self.metric),
            "scale_ratio": {
                "mean": float(ratios.mean()),
                "std": float(ratios.std()),
                "median": float(np.median(ratios)),
                "min": float(ratios.min()),
                "max": float(ratios.max()),
            },
            "images": self.count,
            "skipped_images": self.skipped,
            "crop": self.crop,
            "min_depth_m": self.min_depth,
            "max_depth_m": self.max_depth,
        }
