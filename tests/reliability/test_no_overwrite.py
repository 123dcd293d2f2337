"""Outputs are never silently overwritten: every CLI that writes refuses an existing output without
``--overwrite`` (exit 2, one line naming the path), leaves it untouched, and replaces it with it."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from dynadepth_core.cli.main import main
from tests.core.training.conftest import TINY_H, TINY_W, tiny_config_dict

SENTINEL = "keep me\n"


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("drive")
    assert main(["synth", "--out", str(root / "bag"), "--frames", "3", "--width", str(TINY_W), "--height",
                 str(TINY_H), "--workers", "1", "--supersample", "1", "--kitti-raw", str(root / "raw")]) == 0
    day = next((root / "raw").iterdir())
    return {"root": root, "bag": root / "bag", "day": day, "sync": next(day.glob("*_sync")),
            "extract": next(day.glob("*_extract"))}


def _existing(path: Path, as_dir: bool = True) -> Path:
    if as_dir:
        path.mkdir(parents=True)
        (path / "precious.txt").write_text(SENTINEL)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(SENTINEL)
    return path


def _untouched(path: Path) -> bool:
    f = path / "precious.txt" if path.is_dir() else path
    return f.read_text() == SENTINEL


def _refused(capsys: pytest.CaptureFixture[str], rc: int, path: Path) -> None:
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and str(path) in err[0] and "exist" in err[0], err


def test_synth_kitti2bag_replay_refuse_then_overwrite(
    drive: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _existing(tmp_path / "synth_out")
    synth = ["synth", "--out", str(out), "--frames", "3", "--width", "64", "--height", "32", "--workers", "1",
             "--supersample", "1"]
    _refused(capsys, main(synth), out)
    assert _untouched(out)
    raw = _existing(tmp_path / "raw_out")
    _refused(capsys, main([*synth[:2], str(tmp_path / "fresh"), *synth[3:], "--kitti-raw", str(raw)]), raw)
    assert _untouched(raw)

    kout = _existing(tmp_path / "kitti_out")
    kitti = ["kitti2bag", "--drive", str(drive["sync"]), "--extract", str(drive["extract"]), "--calib",
             str(drive["day"]), "--out", str(kout), "--no-progress"]
    _refused(capsys, main(kitti), kout)
    assert _untouched(kout)
    assert main([*kitti, "--overwrite"]) == 0
    assert (kout / "metadata.yaml").is_file() and not (kout / "precious.txt").exists()

    rout = _existing(tmp_path / "replay_out")
    replay = ["replay", "--bag", str(drive["bag"]), "--out", str(rout), "--checkpoint", "random", "--no-progress",
              "--input-size", "64", "128"]
    _refused(capsys, main(replay), rout)
    assert _untouched(rout)
    assert main([*replay, "--overwrite"]) == 0
    assert (rout / "metadata.yaml").is_file()


def test_train_out_on_an_existing_run_needs_resume(drive: dict[str, Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "train.yaml"
    cfg.write_text(yaml.safe_dump(tiny_config_dict(optim={"max_steps": 1, "batch_size": 1})))
    run = tmp_path / "run"
    args = ["train", "--config", str(cfg), "--bag", str(drive["bag"]), "--out", str(run), "--quiet", "--device", "cpu"]
    assert main(args) == 0
    before = (run / "model.pt").read_bytes()
    rc = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "--resume" in err[-1] and str(run) in err[-1], err
    assert (run / "model.pt").read_bytes() == before


def test_eval_json_and_report_refuse_existing_outputs(drive: dict[str, Path], tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    js = _existing(tmp_path / "metrics.json", as_dir=False)
    rep = _existing(tmp_path / "report")
    rc = main(["eval", "--bag", str(drive["bag"]), "--checkpoint", "random", "--random-preset", "cpu",
               "--no-progress", "--input-size", "64", "128", "--json", str(js), "--report", str(rep)])
    assert _untouched(js) and _untouched(rep)
    _refused(capsys, rc, js)
    rc = main(["eval", "--bag", str(drive["bag"]), "--checkpoint", "random", "--random-preset", "cpu",
               "--no-progress", "--input-size", "64", "128", "--json", str(js), "--overwrite"])
    assert rc == 0 and not _untouched(js)
