"""The training loop on a tiny synthetic bag: the loss falls, resume is exact, NaN steps are skipped."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from dynadepth_core.cli.main import main as cli_main
from dynadepth_core.data.sample import Sample
from dynadepth_core.training import step as step_module
from dynadepth_core.training.checkpoint import load_model
from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.data import collate
from dynadepth_core.training.errors import TrainingError
from dynadepth_core.training.logger import read_metrics
from dynadepth_core.training.ship import ship_run
from dynadepth_core.training.step import TrainForward, compute_losses
from dynadepth_core.training.trainer import Trainer, TrainRequest

from .conftest import tiny_config_dict


def make_trainer(tmp: Path, datasets: tuple[Any, Any], resume: bool = False, **sections: dict[str, Any]) -> Trainer:
    cfg = config_from_dict(tiny_config_dict(**sections))
    req = TrainRequest(bags=["tiny"], out_dir=tmp, resume=resume, device="cpu", quiet=True)
    return Trainer(cfg, req, datasets=datasets)


def fixed_batch_loss(trainer: Trainer, batch: Sample) -> float:
    fwd = TrainForward(trainer.model, False)
    trainer.model.train()
    with torch.no_grad():
        loss, _ = compute_losses(trainer.opts, trainer.model, batch, fwd(batch.images), trainer.noise)
    return float(loss)


def test_a_few_steps_reduce_the_loss(tmp_path: Path, tiny_datasets: tuple[Any, Any]) -> None:
    trainer = make_trainer(
        tmp_path / "run",
        tiny_datasets,
        optim={"max_steps": 15, "decay_at": 1.0},
        run={"val_every": 15, "checkpoint_every": 15},
    )
    batch = collate([tiny_datasets[0][i] for i in range(4)])
    before = fixed_batch_loss(trainer, batch)
    summary = trainer.run()
    after = fixed_batch_loss(trainer, batch)
    assert after < 0.9 * before
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert len(rows) == 15 and rows[-1]["step"] == "15"
    assert float(rows[-1]["loss_imu"]) > 0 and float(rows[-1]["ekf_gain"]) >= 0 and rows[-1]["val_abs_rel"]
    assert summary["step"] == 15 and (tmp_path / "run" / "model.pt").exists()
    assert list((tmp_path / "run" / "tensorboard").glob("events.out.tfevents.*"))
    assert (tmp_path / "run" / "config.yaml").read_text().startswith("# resolved training config")
    record = ship_run(tmp_path / "run", "shipped", {"train_seeds": [3]}, models_dir=tmp_path / "models")
    _, cfg, meta = load_model(tmp_path / "models" / "shipped.pt")
    assert record["steps"] == 15 and record["velocity_source"] == "gnss" and record["data"]["train_seeds"] == [3]
    assert (cfg.height, cfg.width) == (64, 128) and meta["shipped_as"] == "shipped"
    assert record["gnss_velocity"] == "vehicle" and 0.0 < record["ekf_gain_mean"] < 1.0
    assert record["last_validation_row"]["val_abs_rel"] == rows[-1]["val_abs_rel"]


class Killed(Exception):
    pass


def test_resume_after_a_kill_reproduces_the_uninterrupted_run(
    tmp_path: Path, tiny_datasets: tuple[Any, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    straight = make_trainer(tmp_path / "a", tiny_datasets)
    straight.run()
    final_a = {k: v.clone() for k, v in straight.model.state_dict().items()}

    interrupted = make_trainer(tmp_path / "b", tiny_datasets)
    real_step = Trainer.train_step

    def dying_step(self: Trainer, batch: Sample) -> tuple[bool, dict[str, float]]:
        if self.step == 4:  # after the checkpoint at step 3, in the middle of step 5
            raise Killed
        return real_step(self, batch)

    monkeypatch.setattr(Trainer, "train_step", dying_step)
    with pytest.raises(Killed):
        interrupted.run()
    monkeypatch.setattr(Trainer, "train_step", real_step)
    resumed = make_trainer(tmp_path / "b", tiny_datasets, resume=True)
    assert resumed.step == 3
    resumed.run()
    for k, v in resumed.model.state_dict().items():
        assert torch.equal(v, final_a[k]), k
    rows_a = read_metrics(tmp_path / "a" / "metrics.csv")
    rows_b = read_metrics(tmp_path / "b" / "metrics.csv")
    assert [r["step"] for r in rows_b] == [str(i) for i in range(1, 7)]
    assert [r["loss"] for r in rows_b] == [r["loss"] for r in rows_a]


def test_a_second_run_into_the_same_directory_needs_resume(tmp_path: Path, tiny_datasets: tuple[Any, Any]) -> None:
    make_trainer(tmp_path, tiny_datasets, optim={"max_steps": 1}).run()
    with pytest.raises(TrainingError, match="--resume"):
        make_trainer(tmp_path, tiny_datasets)


def test_non_finite_losses_are_skipped_then_stop(
    tmp_path: Path, tiny_datasets: tuple[Any, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    trainer = make_trainer(tmp_path, tiny_datasets, optim={"max_steps": 10}, run={"max_nonfinite_in_a_row": 3})
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    real = step_module.compute_losses

    def nan_losses(*args: Any, **kw: Any) -> tuple[torch.Tensor, dict[str, float]]:
        loss, logs = real(*args, **kw)
        return loss * float("nan"), logs

    monkeypatch.setattr("dynadepth_core.training.trainer.compute_losses", nan_losses)
    with (
        pytest.warns(UserWarning, match="non-finite"),
        pytest.raises(TrainingError, match="3 non-finite losses in a row"),
    ):
        trainer.run()
    for k, v in trainer.model.state_dict().items():
        if v.is_floating_point() and "running" not in k:
            assert torch.equal(v, before[k]), k


def test_vision_only_and_no_ekf_variants_train(tmp_path: Path, tiny_datasets: tuple[Any, Any]) -> None:
    off = {"imu_photo": False, "consistency": False, "use_ekf": False, "vg": False}
    s = make_trainer(tmp_path / "v", tiny_datasets, method=off, optim={"max_steps": 2}).run()
    assert s["step"] == 2
    rows = read_metrics(tmp_path / "v" / "metrics.csv")
    assert rows[-1]["loss_imu"] == "0" and rows[-1]["ekf_gain"] == ""
    s = make_trainer(tmp_path / "n", tiny_datasets, method={"use_ekf": False}, optim={"max_steps": 2}).run()
    assert float(read_metrics(tmp_path / "n" / "metrics.csv")[-1]["loss_imu"]) > 0


def test_cli_names_a_bad_config_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("optim:\n  lerning_rate: 0.1\n")
    code = cli_main(["train", "--config", str(cfg), "--bag", str(tmp_path), "--out", str(tmp_path / "run")])
    assert code == 2
    assert "unknown config key 'optim.lerning_rate'" in capsys.readouterr().err


def test_init_from_rescales_the_translation_head_without_changing_the_net(
    tmp_path: Path, tiny_datasets: tuple[Any, Any]
) -> None:
    make_trainer(tmp_path / "a", tiny_datasets, optim={"max_steps": 2}).run()
    src, _, _ = load_model(tmp_path / "a" / "model.pt")
    cfg = config_from_dict(tiny_config_dict(model={"pose_trans_gain": 10.0}))
    req = TrainRequest(
        bags=["tiny"], out_dir=tmp_path / "b", device="cpu", quiet=True, init_from=tmp_path / "a" / "model.pt"
    )
    warm = Trainer(cfg, req, datasets=tiny_datasets)
    assert warm.step == 2 and warm.model.cfg.pose_trans_gain == 10.0
    warm.model.eval()
    x, y = torch.rand(1, 3, 64, 128), torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        torch.testing.assert_close(warm.model.pose(x, y).trans, src.pose(x, y).trans)
    # the calibrations come with the weights (a shipped model's depth level and covariance factors)
    ckpt = torch.load(tmp_path / "a" / "model.pt", weights_only=True)
    ckpt["model_config"]["depth_scale"] = 1.1
    torch.save(ckpt, tmp_path / "cal.pt")
    plain = config_from_dict(tiny_config_dict(optim={"max_steps": 3}))
    warm2 = Trainer(plain, TrainRequest(bags=["t"], out_dir=tmp_path / "d", device="cpu", quiet=True,
                                        init_from=tmp_path / "cal.pt"), datasets=tiny_datasets)
    assert warm2.model.cfg.depth_scale == 1.1 and plain.model.depth_scale == 1.0
    warm2.run()  # ... and a resume of that run keeps them, although its config says 1
    resumed = Trainer(plain, TrainRequest(bags=["t"], out_dir=tmp_path / "d", device="cpu", quiet=True, resume=True),
                      datasets=tiny_datasets)
    assert resumed.step == 3 and resumed.model.cfg.depth_scale == 1.1
    bad = config_from_dict(tiny_config_dict(model={"encoder_width": 0.25}))
    with pytest.raises(TrainingError, match="differs"):
        Trainer(
            bad,
            TrainRequest(
                bags=["t"], out_dir=tmp_path / "c", device="cpu", quiet=True, init_from=tmp_path / "a" / "model.pt"
            ),
            datasets=tiny_datasets,
        )


def test_frame_stride_reaches_the_training_set_only(tmp_path: Path, tiny_bag: Path) -> None:
    cfg = config_from_dict(tiny_config_dict(data={"frame_stride": 2, "cache_in_memory": False}, optim={"max_steps": 1}))
    req = TrainRequest(bags=[str(tiny_bag)], val_bags=[str(tiny_bag)], out_dir=tmp_path / "run", device="cpu",
                       quiet=True)
    trainer = Trainer(cfg, req)
    assert trainer.val_set is not None
    # 10 frames: two phases of 5 frames, 3 triplets each, spanning 2 frame periods; validation keeps 1
    assert len(trainer.train_set) == 6 and len(trainer.val_set) == 8  # type: ignore[arg-type]
    assert trainer.train_set[0].stamps_ns.diff().tolist() == [200_000_000, 200_000_000]
    assert trainer.val_set[0].stamps_ns.diff().tolist() == [100_000_000, 100_000_000]
    assert trainer.run()["step"] == 1


@pytest.mark.parametrize(("key", "column", "extra_calls", "upper"), [
    ("geometry_consistency", "loss_gc", 2, 1.0),  # the two sources' depth
    ("occlusion_invariance", "loss_occ", 1, 5.0),  # the target with pasted occluders
])
def test_extra_depth_terms_run_their_depth_passes_only_when_on(
    tmp_path: Path, tiny_datasets: tuple[Any, Any], key: str, column: str, extra_calls: int, upper: float
) -> None:
    """loss.geometry_consistency / loss.occlusion_invariance: > 0 adds the term (logged) and runs the depth net
    that many more times per step; 0 (default) computes neither; a negative weight is refused."""
    calls: dict[float, int] = {}
    for weight in (0.0, 0.5):
        trainer = make_trainer(tmp_path / f"g{weight}", tiny_datasets, loss={key: weight}, optim={"max_steps": 2})
        seen: list[int] = []
        hook = trainer.model.depth_encoder.register_forward_hook(lambda *_, seen=seen: seen.append(1))
        trainer.run()
        hook.remove()
        calls[weight] = len(seen)
        last = read_metrics(tmp_path / f"g{weight}" / "metrics.csv")[-1]
        if weight:
            assert 0.0 < float(last[column]) < upper
        else:
            assert last.get(column, "") in ("", None)
    assert calls[0.5] >= (1 + extra_calls) * 2 and calls[0.5] - calls[0.0] == extra_calls * 2, calls  # 2 steps
    with pytest.raises(Exception, match=key):
        config_from_dict(tiny_config_dict(loss={key: -1.0}))

