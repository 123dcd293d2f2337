"""Checkpoints: atomic round trip with weights_only loading, fp16 export, clear mismatch errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from dynadepth_core.nets import ModelConfig, build_model
from dynadepth_core.training.checkpoint import (
    FORMAT,
    baseline_checkpoint_path,
    default_checkpoint_path,
    export_inference_checkpoint,
    load_model,
    read_checkpoint,
    save_checkpoint,
)
from dynadepth_core.training.errors import CheckpointError


def tiny_model() -> torch.nn.Module:
    torch.manual_seed(0)
    cfg = ModelConfig(
        encoder_width=0.125,
        pose_encoder_width=0.125,
        decoder_width=0.25,
        height=64,
        width=128,
        scales=(0,),
        vg_net="none",
    )
    return build_model(cfg).eval()


def test_round_trip_reproduces_the_depth(tmp_path: Path) -> None:
    model = tiny_model()
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, model, {"optim": {"lr": 1e-4}}, {"step": 7, "seeds": [1, 2]})
    raw = torch.load(path, weights_only=True)  # no pickled code inside
    assert raw["format"] == FORMAT and raw["model_config"]["height"] == 64
    loaded, cfg, meta = load_model(path, "cpu")
    x = torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        torch.testing.assert_close(loaded.predict_depth(x), model.predict_depth(x))
    assert cfg == model.cfg and meta["step"] == 7 and meta["input_size"] == [64, 128]
    assert meta["train_config"]["optim"]["lr"] == 1e-4
    assert not list(tmp_path.glob(".*tmp*"))  # the temp file of the atomic write is gone


def test_fp16_export_is_smaller_and_close(tmp_path: Path) -> None:
    model = tiny_model()
    save_checkpoint(tmp_path / "full.pt", model, {}, {"step": 1}, resume_state={"optimizer": {"x": torch.zeros(1000)}})
    export_inference_checkpoint(tmp_path / "full.pt", tmp_path / "half.pt", {"note": "shipped"})
    assert (tmp_path / "half.pt").stat().st_size < (tmp_path / "full.pt").stat().st_size
    assert "optimizer" not in read_checkpoint(tmp_path / "half.pt")
    loaded, _, meta = load_model(tmp_path / "half.pt")
    x = torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        torch.testing.assert_close(loaded.predict_depth(x), model.predict_depth(x), rtol=2e-2, atol=0.0)
    assert meta["note"] == "shipped"


def test_mismatches_are_clear_errors(tmp_path: Path) -> None:
    model = tiny_model()
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, model)
    with pytest.raises(CheckpointError, match=r"trained at 128x64 but 320x96 was expected"):
        load_model(path, expect_size=(96, 320))
    with pytest.raises(CheckpointError, match="does not exist"):
        load_model(tmp_path / "nope.pt")
    ckpt = read_checkpoint(path)
    ckpt["model_config"]["encoder_width"] = 0.25
    torch.save(ckpt, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="weights do not match the model config"):
        load_model(tmp_path / "other.pt")
    torch.save({"state_dict": model.state_dict()}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a dynadepth-checkpoint-v1"):
        load_model(tmp_path / "foreign.pt")
    (tmp_path / "garbage.pt").write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="cannot load checkpoint"):
        load_model(tmp_path / "garbage.pt")


def test_shipped_model_paths_are_package_data() -> None:
    assert default_checkpoint_path().name == "dynadepth_default.pt"
    assert baseline_checkpoint_path().name == "vision_only.pt"
    assert default_checkpoint_path().parent.name == "models"
    assert default_checkpoint_path().parent.parent.name == "dynadepth_core"
