"""Training a focal-normalised depth net (``model.focal_ref_over_width``): the step's warps take the
canonical depth times the batch's ``(fx / W) / ref``, and validation scores the same metric depth."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from dynadepth_core.data.sample import collate
from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.trainer import Trainer, TrainRequest
from dynadepth_core.training.validation import validate_depth

from .conftest import tiny_config_dict


def _first_loss(tmp: Path, datasets: tuple[Any, Any], focal_ref: float) -> tuple[float, Trainer]:
    cfg = config_from_dict(tiny_config_dict(model={"focal_ref_over_width": focal_ref},
                                            method={"pose_trans_init": "none"}))
    trainer = Trainer(cfg, TrainRequest(bags=["tiny"], out_dir=tmp, device="cpu", quiet=True), datasets=datasets)
    batch = next(trainer.batches.iterate(0))[1]
    _, logs = trainer.train_step(batch)
    return logs["loss"], trainer


def test_focal_factor_enters_the_warps_and_validation(tmp_path: Path, tiny_datasets: tuple[Any, Any]) -> None:
    K = collate([tiny_datasets[0][0]]).K[0]
    fx_over_w = float(K[0, 0]) / 128.0
    plain, _ = _first_loss(tmp_path / "a", tiny_datasets, 0.0)
    same, _ = _first_loss(tmp_path / "b", tiny_datasets, fx_over_w)  # factor 1: the original model's loss
    half, trainer = _first_loss(tmp_path / "c", tiny_datasets, fx_over_w / 2)  # factor 2: depth doubled
    assert abs(same - plain) <= 1e-5 * abs(plain), (same, plain)
    assert abs(half - plain) > 1e-3 * abs(plain), (half, plain)  # the warps saw another depth
    model = trainer.model
    img = collate([tiny_datasets[1][0]]).images[:, 1]
    with torch.no_grad():
        torch.testing.assert_close(model.predict_depth(img, K[None]), 2.0 * model.predict_canonical_depth(img))
    res = validate_depth(model, tiny_datasets[1], torch.device("cpu"), max_samples=2)
    assert res["val_samples"] == 2 and 0.0 <= res["val_depth_at_max"] < 1.0
