"""Damaged and mislabelled bags through every CLI: non-zero exit, one line naming the file and the problem.

Bags: truncated / overwritten-in-the-middle / empty storage files (mcap and sqlite3), a missing
or garbled metadata.yaml, other topic names, unknown message types. CLIs: ``inspect``,
``replay``, ``eval``, ``train`` in process (``main()``; an escaping exception would fail the
test, which is what a traceback is), ``kitti2bag`` on a broken drive. ``inspect`` of a truncated
multi-chunk mcap reports where the damage starts and counts the intact messages before it.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from dynadepth_core.cli.main import main
from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag
from tests.core.training.conftest import tiny_config_dict
from tests.reliability.bag_faults import build_cases, data_file, truncated

BROKEN = [
    ("truncated_mcap", "File end magic is invalid"),
    ("overwritten_mcap", "damaged or truncated"),
    ("empty_file_mcap", "empty"),
    ("no_metadata_mcap", "without metadata.yaml"),
    ("garbled_metadata_mcap", "metadata.yaml"),
    ("truncated_sqlite3", "malformed"),
    ("overwritten_sqlite3", "malformed"),
    ("empty_file_sqlite3", "missing tables"),
    ("no_metadata_sqlite3", "without metadata.yaml"),
    ("garbled_metadata_sqlite3", "metadata.yaml"),
    ("unknown_types", "has type"),
]


@pytest.fixture(scope="module")
def cases(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return build_cases(tmp_path_factory.mktemp("bags"))


@pytest.fixture(scope="module")
def train_config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "train.yaml"
    path.write_text(yaml.safe_dump(tiny_config_dict(optim={"max_steps": 2, "batch_size": 1})))
    return path


def _one_line_error(capsys: pytest.CaptureFixture[str], rc: int, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if "Warning" not in ln and ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _commands(name: str, bag: Path, tmp: Path, config: Path) -> dict[str, list[str]]:
    return {
        "replay": ["replay", "--bag", str(bag), "--out", str(tmp / f"replay_{name}"), "--checkpoint", "random",
                   "--no-progress"],
        "eval": ["eval", "--bag", str(bag), "--checkpoint", "random", "--random-preset", "cpu", "--no-progress",
                 "--input-size", "64", "64"],
        "train": ["train", "--config", str(config), "--bag", str(bag), "--out", str(tmp / f"run_{name}"), "--quiet",
                  "--device", "cpu"],
    }


@pytest.mark.parametrize(("name", "problem"), BROKEN)
def test_every_cli_gives_one_line_naming_the_bag(
    cases: dict[str, Path], train_config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    name: str, problem: str,
) -> None:
    bag = cases[name]
    for cli, argv in _commands(name, bag, tmp_path, train_config).items():
        line = _one_line_error(capsys, main(argv), str(bag), problem)
        assert line.startswith(f"dynadepth {cli}: error:"), line
        assert not (tmp_path / f"replay_{name}").exists()  # no half-written output
    rc = main(["inspect", str(bag)])
    out, err = capsys.readouterr()
    assert rc != 0 and "Traceback" not in err
    assert str(bag) in out + err and (problem in out or problem in err), out + err


def test_wrong_topic_names_are_named_with_what_the_bag_has(
    cases: dict[str, Path], train_config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = cases["renamed_topics"]
    cmds = _commands("renamed", bag, tmp_path, train_config)
    for cli in ("replay", "train"):
        _one_line_error(capsys, main(cmds[cli]), str(bag), "/sensors/camera/image_raw")
    _one_line_error(capsys, main(["inspect", str(bag)]), str(bag), "/sensors/camera/image_raw", "--image-topic")
    # with the right names the same bag is read fine
    rc = main(["inspect", str(bag), "--image-topic", "/sensors/camera/image_raw",
               "--camera-info-topic", "/sensors/camera/camera_info", "--imu-topic", "/sensors/imu/data",
               "--tf-static-topic", "/sensors/tf_static", "--gt-depth-topic", "/sensors/ground_truth/depth",
               "--gt-odom-topic", "/sensors/ground_truth/odom"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "6 frames" in out


def test_good_bags_pass(cases: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("good_mcap", "good_sqlite3"):
        assert main(["inspect", str(cases[name])]) == 0
    assert "DAMAGED" not in capsys.readouterr().out


def test_inspect_reports_where_the_damage_of_a_multichunk_mcap_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # ~3 MB of 128x64 images: several 1 MB mcap chunks, so a cut leaves whole chunks intact
    good = write_toy_bag(tmp_path / "long", ToyBagSpec(frames=120, width=128, height=64, with_gt=False))
    cut = truncated(good, tmp_path / "cut", keep=0.7)
    size = data_file(cut).stat().st_size
    assert main(["inspect", str(cut)]) == 1
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "stream scan of" in ln)
    start = int(line.split("damage starts at byte ")[1].split()[0])
    assert 0 < start < size, line  # the last complete record ends before the cut
    intact = int(line.split("/camera/image_raw': ")[1].split(",")[0].rstrip("}"))
    assert 0 < intact < 120, line


def test_kitti2bag_broken_drive_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    calib = tmp_path / "calib"
    calib.mkdir()
    (calib / "calib_cam_to_cam.txt").write_text("P_rect_02: 1 2 three\n")
    (calib / "calib_velo_to_cam.txt").write_text("R: 1 0 0\n")
    (calib / "calib_imu_to_velo.txt").write_text("\x00\x01garbage")
    drive = tmp_path / "2011_09_26_drive_0001_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    for argv, needle in [
        (["--drive", str(tmp_path / "missing"), "--calib", str(calib)], "missing"),
        (["--drive", str(drive), "--calib", str(calib)], str(calib)),
    ]:
        rc = main(["kitti2bag", *argv, "--out", str(tmp_path / "out"), "--no-progress"])
        _one_line_error(capsys, rc, needle)
        assert not (tmp_path / "out").exists()
