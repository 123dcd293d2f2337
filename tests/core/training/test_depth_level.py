"""The depth net's level calibrated from sensors (``training.calibration``: ``ModelConfig.depth_scale``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dynadepth_core.nets import build_model
from dynadepth_core.nets.errors import NetError
from dynadepth_core.nets.model import ModelConfig
from dynadepth_core.training.calibration import calibrate_checkpoint, fit_depth_scale
from dynadepth_core.training.checkpoint import read_checkpoint, save_checkpoint
from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.errors import TrainingError

from .conftest import tiny_config_dict


def test_depth_scale_multiplies_the_depth_and_is_checked() -> None:
    torch.manual_seed(0)
    cfg = config_from_dict(tiny_config_dict()).model
    model = build_model(cfg).eval()
    img = torch.rand(1, 3, cfg.height, cfg.width)
    with torch.no_grad():
        d1 = model.predict_depth(img)
        model.cfg = ModelConfig.from_dict({**cfg.to_dict(), "depth_scale": 1.25})
        d2 = model.predict_depth(img)
    torch.testing.assert_close(d2, 1.25 * d1)
    assert ModelConfig().depth_scale == 1.0  # old checkpoints (no key) load uncalibrated
    with pytest.raises(NetError, match="depth_scale"):
        ModelConfig.from_dict({**cfg.to_dict(), "depth_scale": 0.0})


def test_fit_depth_scale_takes_the_median_and_refuses_too_few_intervals() -> None:
    rng = np.random.default_rng(1)
    r = np.log(1.04) + rng.standard_t(3, 500) * 0.02  # heavy-tailed steps 4 % long
    res = {"log_ratio": r, "bag_index": np.repeat([0, 1], 250), "intervals": np.asarray(520)}
    out = fit_depth_scale(res, current=2.0)
    assert out["depth_scale"] == pytest.approx(2.0 / 1.04, rel=0.005)
    assert out["level_before_pct"] == pytest.approx(4.0, abs=0.5)
    assert set(out["level_per_bag_pct"]) == {"0", "1"} and out["intervals"] == 500
    with pytest.raises(TrainingError, match="need 20"):
        fit_depth_scale({"log_ratio": r[:5], "bag_index": np.zeros(5), "intervals": np.asarray(5)})


def test_calibrated_checkpoint_reads_level_zero_on_the_same_bag(tmp_path: Path, tiny_bag: Path) -> None:
    """A real (untrained) model and a real bag: the fitted factor goes into the checkpoint, and the same
    calibration of that checkpoint then finds its level at 0 (the tracks' step scales exactly with the depth);
    the pose-net covariance calibration still runs beside it."""
    torch.manual_seed(0)
    tc = tiny_config_dict()
    model = build_model(config_from_dict(tc).model)
    src = tmp_path / "model.pt"
    save_checkpoint(src, model, train_config=tc)
    first = calibrate_checkpoint(src, [tiny_bag], tmp_path / "cal.pt", min_level_intervals=5)
    level = first["depth_level"]
    assert level["intervals"] >= 5
    ckpt = read_checkpoint(tmp_path / "cal.pt")
    assert ckpt["model_config"]["depth_scale"] == pytest.approx(level["depth_scale"])
    assert ckpt["meta"]["depth_level_calibration"]["depth_scale"] == pytest.approx(level["depth_scale"])
    assert len(ckpt["model_config"]["pose_cov_scale"]) == 6
    again = calibrate_checkpoint(tmp_path / "cal.pt", [tiny_bag], tmp_path / "cal2.pt",
                                 min_level_intervals=5)["depth_level"]
    assert abs(again["level_before_pct"]) < 0.05
    assert again["depth_scale"] == pytest.approx(level["depth_scale"], rel=5e-4)
    plain = calibrate_checkpoint(src, [tiny_bag], tmp_path / "cov_only.pt", depth_level=False)
    assert plain["depth_level"] is None
    assert read_checkpoint(tmp_path / "cov_only.pt")["model_config"].get("depth_scale", 1.0) == 1.0


def test_a_level_far_off_names_the_bags() -> None:
    res = {"log_ratio": np.full(30, np.log(8.0)), "bag_index": np.zeros(30), "intervals": np.asarray(30)}
    with pytest.raises(TrainingError, match="check the validation bags"):
        fit_depth_scale(res)


def test_cli_calibrate_writes_the_calibrated_checkpoint(tmp_path: Path, tiny_bag: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from dynadepth_core.cli.main import main

    torch.manual_seed(0)
    tc = tiny_config_dict()
    src = tmp_path / "model.pt"
    save_checkpoint(src, build_model(config_from_dict(tc).model), train_config=tc)
    assert main(["calibrate", "--checkpoint", str(src), "--val-bag", str(tiny_bag), "--out", str(src)]) == 2
    assert "is the input checkpoint" in capsys.readouterr().err
    # the tiny bag has 9 intervals, under the 20 a level needs: the error names the fix
    out = str(tmp_path / "c.pt")
    assert main(["calibrate", "--checkpoint", str(src), "--val-bag", str(tiny_bag), "--out", out]) == 2
    assert "--no-depth-level" in capsys.readouterr().err and not (tmp_path / "c.pt").exists()
    assert main(["calibrate", "--checkpoint", str(src), "--val-bag", str(tiny_bag), "--no-depth-level",
                 "--out", str(tmp_path / "c.pt")]) == 0
    assert "pose_cov_scale" in capsys.readouterr().out and (tmp_path / "c.pt").exists()
