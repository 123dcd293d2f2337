"""Depth metrics: perfect, 2x, hand-computed values, masks and per-image accumulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.metrics import (
    DEPTH_KEYS,
    DepthAccumulator,
    depth_metrics,
    evaluation_mask,
    garg_crop_mask,
    median_scale,
)


def _scene(seed: int = 0, shape: tuple[int, int] = (24, 40), far_m: float = 60.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    gt = rng.uniform(2.0, far_m, size=shape)
    gt[rng.random(shape) < 0.2] = np.nan  # sparse like lidar
    return gt


def test_perfect_prediction_is_exact_in_metric_mode() -> None:
    gt = _scene()
    pred = np.nan_to_num(gt, nan=10.0)
    acc = DepthAccumulator(crop="none")
    acc.add(pred, gt)
    summary = acc.summary()
    for mode in ("metric", "median_scaled"):
        assert summary[mode]["abs_rel"] == 0.0
        assert summary[mode]["rmse"] == 0.0
        assert summary[mode]["a1"] == 1.0
    assert summary["scale_ratio"]["mean"] == 1.0
    assert summary["scale_ratio"]["std"] == 0.0


def test_twice_too_far_gives_ratio_half_and_zero_scaled_error() -> None:
    acc = DepthAccumulator(crop="garg")
    for seed in range(3):
        gt = _scene(seed, (64, 96), far_m=39.0)  # 2x stays below the 80 m cap
        acc.add(2.0 * np.nan_to_num(gt, nan=5.0), gt)
    summary = acc.summary()
    assert summary["scale_ratio"]["mean"] == pytest.approx(0.5, abs=1e-12)
    assert summary["scale_ratio"]["std"] == pytest.approx(0.0, abs=1e-12)
    assert summary["median_scaled"]["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert summary["median_scaled"]["a1"] == 1.0
    # metric mode is not rescaled: every pixel is off by 100 %
    assert summary["metric"]["abs_rel"] == pytest.approx(1.0, abs=1e-12)
    assert summary["metric"]["a3"] == 0.0
    assert summary["images"] == 3


def test_hand_computed_example() -> None:
    gt = np.array([[2.0, 4.0], [5.0, 10.0]])
    pred = np.array([[1.0, 4.0], [10.0, 8.0]])
    out = depth_metrics(pred, gt)
    ln2, ln125 = math.log(2.0), math.log(1.25)
    assert out["abs_rel"] == pytest.approx((0.5 + 0.0 + 1.0 + 0.2) / 4)
    assert out["sq_rel"] == pytest.approx((0.5 + 0.0 + 5.0 + 0.4) / 4)
    assert out["rmse"] == pytest.approx(math.sqrt((1 + 0 + 25 + 4) / 4))
    assert out["rmse_log"] == pytest.approx(math.sqrt((2 * ln2**2 + ln125**2) / 4))
    # ratios max(gt/pred, pred/gt) = 2, 1, 2, 1.25 (1.25 is not < 1.25)
    assert (out["a1"], out["a2"], out["a3"]) == (0.25, 0.5, 0.5)
    assert out["scale_ratio"] == pytest.approx(4.5 / 6.0)
    assert median_scale(pred, gt) == pytest.approx(0.75)
    scaled = depth_metrics(pred, gt, median_scaling=True)
    assert scaled["abs_rel"] == pytest.approx(np.mean(np.abs(gt - 0.75 * pred) / gt))


def test_prediction_is_clipped_to_the_depth_caps() -> None:
    gt = np.array([[10.0, 20.0]])
    out = depth_metrics(np.array([[500.0, 20.0]]), gt, max_depth=80.0)
    assert out["abs_rel"] == pytest.approx(((80.0 - 10.0) / 10.0) / 2)


def test_masks_cap_depth_and_crop() -> None:
    gt = np.full((100, 200), 10.0)
    gt[0, 0] = 90.0
    gt[50, 100] = 1e-4
    gt[60, 60] = np.nan
    mask = evaluation_mask(gt, crop="none")
    assert not mask[0, 0] and not mask[50, 100] and not mask[60, 60]
    assert mask.sum() == 100 * 200 - 3
    crop = garg_crop_mask(100, 200)
    assert crop.sum() == (99 - 40) * (192 - 7)
    assert not crop[39, 100] and crop[40, 100] and not crop[99, 100] and not crop[50, 6] and crop[50, 7]
    with pytest.raises(EvaluationError, match="unknown crop"):
        evaluation_mask(gt, crop="eigen")


def test_accumulator_means_over_images_not_pixels() -> None:
    acc = DepthAccumulator(crop="none")
    acc.add(np.full((2, 2), 11.0), np.full((2, 2), 10.0))  # abs_rel 0.1
    gt_big = np.full((8, 8), 10.0)
    acc.add(np.full((8, 8), 13.0), gt_big)  # abs_rel 0.3, 16x the pixels
    assert acc.summary()["metric"]["abs_rel"] == pytest.approx(0.2)
    assert acc.summary()["scale_ratio"]["mean"] == pytest.approx((10 / 11 + 10 / 13) / 2)
    assert set(acc.summary()["metric"]) == set(DEPTH_KEYS)


def test_accepts_torch_and_skips_empty_images() -> None:
    acc = DepthAccumulator(crop="none")
    assert acc.add(torch.ones(1, 4, 4), torch.full((1, 4, 4), float("nan"))) is None
    assert acc.skipped == 1
    with pytest.raises(EvaluationError, match="no image had valid ground-truth depth"):
        acc.summary()
    with pytest.raises(EvaluationError, match="differ in shape"):
        depth_metrics(np.ones((4, 4)), np.ones((4, 5)))
