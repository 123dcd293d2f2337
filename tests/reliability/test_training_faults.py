"""Training faults: SIGKILL during a checkpoint write, disk full, corrupt checkpoints, NaN losses.

Tiny model (tests/core/training's 128x64 preset, ~60k parameters), a 8-frame toy bag, 4 steps with
a checkpoint after every step.
"""

from __future__ import annotations

import errno
import io
import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml

from dynadepth_core.cli.main import main
from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag
from dynadepth_core.training import checkpoint as ckpt_mod
from dynadepth_core.training.checkpoint import read_checkpoint
from tests.conftest import REPO
from tests.core.training.conftest import TINY_H, TINY_W, tiny_config_dict

STEPS = 4


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("train")
    bag = write_toy_bag(root / "bag", ToyBagSpec(frames=8, width=TINY_W, height=TINY_H))
    cfg = root / "train.yaml"
    cfg.write_text(yaml.safe_dump(tiny_config_dict(
        optim={"max_steps": STEPS, "batch_size": 1}, run={"checkpoint_every": 1, "max_nonfinite_in_a_row": 3},
    )))
    return {"root": root, "bag": bag, "cfg": cfg}


def _args(setup: dict[str, Path], out: Path, *extra: str) -> list[str]:
    return ["--config", str(setup["cfg"]), "--bag", str(setup["bag"]), "--out", str(out), "--quiet",
            "--device", "cpu", *extra]


def _step(path: Path) -> int:
    return int(read_checkpoint(path)["meta"]["step"])


def _finite_weights(path: Path) -> bool:
    state = read_checkpoint(path)["model_state"]
    return all(bool(torch.isfinite(v).all()) for v in state.values() if v.is_floating_point())


def test_sigkill_during_a_checkpoint_write_resumes_from_the_last_complete_one(
    setup: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    run = setup["root"] / "killed"
    proc = subprocess.run(
        [sys.executable, "-m", "tests.reliability.train_kill_worker", "3", "--", *_args(setup, run)],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stdout + proc.stderr
    assert "KILLING during checkpoint write 3" in proc.stdout
    last = run / "checkpoints" / "last.pt"
    assert _step(last) == 2  # the 3rd write (step 3) died half-way; last.pt is still step 2, complete
    partial = [p for p in last.parent.iterdir() if p.name != "last.pt"]
    assert len(partial) == 1 and partial[0].stat().st_size < last.stat().st_size  # the half-written temp
    assert main(["train", *_args(setup, run, "--resume")]) == 0, capsys.readouterr().err
    assert _step(last) == STEPS and _finite_weights(last)
    assert [p.name for p in last.parent.iterdir() if p.name.startswith(".")] == []  # the killed temp is gone
    summary = json.loads((run / "run.json").read_text())
    assert summary["step"] == STEPS


def test_stale_temp_files_of_killed_runs_do_not_accumulate(tmp_path: Path) -> None:
    """A killed write leaves ``.last.pt.tmp<pid>``; the next successful save cleans it up."""
    from dynadepth_core.training.checkpoint import atomic_torch_save

    ckpt_dir = tmp_path / "checkpoints"
    ckpt_dir.mkdir()
    stale = ckpt_dir / ".last.pt.tmp99999"
    stale.write_bytes(b"half a checkpoint")
    atomic_torch_save({"x": torch.zeros(2)}, ckpt_dir / "last.pt")
    assert sorted(p.name for p in ckpt_dir.iterdir()) == ["last.pt"]


def test_disk_full_during_a_write_keeps_the_previous_checkpoint(
    setup: dict[str, Path], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    run = setup["root"] / "full"
    real_save = torch.save
    calls = {"n": 0}

    def save_until_full(obj: Any, f: Any, *args: Any, **kwargs: Any) -> None:
        calls["n"] += 1
        if calls["n"] < 2:
            return real_save(obj, f, *args, **kwargs)
        buf = io.BytesIO()
        real_save(obj, buf)
        f.write(buf.getvalue()[:4096])
        raise OSError(errno.ENOSPC, "No space left on device")  # what write(2) raises: no file name

    monkeypatch.setattr(ckpt_mod.torch, "save", save_until_full)
    rc = main(["train", *_args(setup, run)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "No space left on device" in err[-1], err
    last = run / "checkpoints" / "last.pt"
    assert _step(last) == 1 and _finite_weights(last)  # the previous checkpoint, intact
    assert [p.name for p in last.parent.iterdir()] == ["last.pt"]  # the partial temp file was removed
    monkeypatch.setattr(ckpt_mod.torch, "save", real_save)
    assert main(["train", *_args(setup, run, "--resume")]) == 0  # space is back: resume goes on
    assert _step(last) == STEPS


def test_disk_full_message_names_the_file(setup: dict[str, Path], monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    def full(obj: Any, f: Any, *args: Any, **kwargs: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ckpt_mod.torch, "save", full)
    run = setup["root"] / "full2"
    assert main(["train", *_args(setup, run)]) == 2
    assert "last.pt" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["truncated", "zeros", "not_a_checkpoint"])
def test_resume_refuses_a_corrupt_checkpoint_with_one_line(
    setup: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    run = tmp_path / "run"
    assert main(["train", *_args(setup, run, "--max-steps", "1")]) == 0
    last = run / "checkpoints" / "last.pt"
    data = last.read_bytes()
    if damage == "truncated":
        last.write_bytes(data[: len(data) // 3])
    elif damage == "zeros":
        last.write_bytes(bytes(len(data)))
    else:
        torch.save({"hello": torch.zeros(2)}, last)
    capsys.readouterr()
    assert main(["train", *_args(setup, run, "--resume")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(last) in err[0], err


def _nan_losses(monkeypatch: pytest.MonkeyPatch, bad_steps: set[int] | None) -> None:
    """compute_losses returns a NaN loss on ``bad_steps`` (all steps if None)."""
    from dynadepth_core.training import trainer

    real = trainer.compute_losses
    calls = {"n": 0}

    def nan_losses(*args: Any, **kwargs: Any) -> tuple[torch.Tensor, dict[str, float]]:
        loss, logs = real(*args, **kwargs)
        calls["n"] += 1
        if bad_steps is None or calls["n"] in bad_steps:
            loss = loss * float("nan")
        return loss, logs

    monkeypatch.setattr(trainer, "compute_losses", nan_losses)


def test_nan_losses_are_skipped_with_a_warning(
    setup: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, recwarn: pytest.WarningsRecorder
) -> None:
    _nan_losses(monkeypatch, {2, 3})
    run = tmp_path / "run"
    assert main(["train", *_args(setup, run)]) == 0
    skipped = [str(w.message) for w in recwarn if "non-finite loss" in str(w.message)]
    assert len(skipped) == 2, skipped
    summary = json.loads((run / "run.json").read_text())
    assert summary["nonfinite_skipped"] == 2 and summary["step"] == STEPS
    assert _finite_weights(run / "checkpoints" / "last.pt") and _finite_weights(run / "model.pt")


def test_nan_losses_in_a_row_stop_with_a_clear_message(
    setup: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _nan_losses(monkeypatch, None)
    run = tmp_path / "run"
    with pytest.warns(UserWarning, match="non-finite loss or gradient"):
        rc = main(["train", *_args(setup, run)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert "3 non-finite losses in a row" in err[-1] and "diverged" in err[-1], err
    last = run / "checkpoints" / "last.pt"
    assert _step(last) == 2 and _finite_weights(last)  # skipped steps never write NaN weights


def test_too_small_model_resolution_is_a_config_error(setup: dict[str, Path], tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "small.yaml"
    small = tiny_config_dict(optim={"max_steps": 1, "batch_size": 1})
    small["model"].update({"height": 32, "width": 64})
    cfg.write_text(yaml.safe_dump(small))
    bag = write_toy_bag(tmp_path / "bag", ToyBagSpec(frames=4, width=64, height=32))
    rc = main(["train", "--config", str(cfg), "--bag", str(bag), "--out", str(tmp_path / "run"), "--quiet",
               "--device", "cpu"])
    assert rc == 2 and "height" in capsys.readouterr().err
