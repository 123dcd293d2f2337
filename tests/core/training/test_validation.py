"""Validation during training: a depth head saturated at max_depth (a dead run) is reported."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.trainer import Trainer, TrainRequest
from dynadepth_core.training.validation import SATURATED_SHARE, saturation_message, validate_depth
from tests.core.training.conftest import tiny_config_dict


def test_a_saturated_depth_head_is_reported(tmp_path: Path, tiny_datasets: tuple[Any, Any],
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = config_from_dict(tiny_config_dict())
    trainer = Trainer(cfg, TrainRequest(bags=["tiny"], out_dir=tmp_path, device="cpu", quiet=True),
                      datasets=tiny_datasets)
    model, val = trainer.model, tiny_datasets[1]
    healthy = validate_depth(model, val, torch.device("cpu"))
    assert healthy["val_samples"] > 0 and healthy["val_depth_at_max"] < 0.01  # a fresh net starts at init_depth
    assert saturation_message(10, healthy["val_depth_at_max"], model.cfg.max_depth) is None

    def at_max(img: torch.Tensor, K: torch.Tensor | None = None) -> torch.Tensor:  # a collapsed head: max_depth
        return torch.full((img.shape[0], 1, *img.shape[-2:]), model.cfg.max_depth)

    monkeypatch.setattr(model, "predict_depth", at_max)
    dead = validate_depth(model, val, torch.device("cpu"))
    assert dead["val_depth_at_max"] == 1.0 > SATURATED_SHARE
    trainer.step = 600
    with pytest.warns(UserWarning, match=r"step 600: the depth net predicts max_depth .*align_start"):
        trainer.validate()
    assert saturation_message(1, float("nan"), 100.0) is None  # no validation pixels: nothing to say
