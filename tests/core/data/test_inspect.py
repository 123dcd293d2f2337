"""`dynadepth inspect`: the report of a clean bag, an IMU gap, a truncated bag and bad paths."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from dynadepth_core.cli.main import main
from dynadepth_core.data.bag_inspect import inspect_bag
from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag


def test_report_of_a_bag_with_an_imu_gap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_toy_bag(tmp_path / "gap", ToyBagSpec(frames=20, width=32, height=16, gap_start_s=0.62, gap_s=0.5))
    rep = inspect_bag(bag)
    rates = {t["topic"]: t["rate_hz"] for t in rep["topics"]}
    assert rates["/camera/image_raw"] == pytest.approx(10.0) and rates["/imu/data"] == pytest.approx(100.0)
    assert rep["imu"]["max_gap_s"] == pytest.approx(0.51) and rep["imu"]["gaps_over_threshold"] == 1
    iv = rep["intervals"]
    assert (iv["total"], iv["accepted"], iv["rejected"]) == (19, 13, {"IMU gap": 6})
    assert iv["triplets"] == {"total": 18, "accepted": 11}  # the same as BagDataset (test_dataset.py)
    assert rep["rig"]["ok"] and rep["ground_truth"]["depth_frames"] == 20 and rep["problems"] == []

    out = tmp_path / "rep.json"
    assert main(["inspect", str(bag), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "11/18 triplets accepted" in text and "rejected 6 x IMU gap" in text
    assert "interval [6, 7] at 1700000000600000000 ns: IMU gap (0.510 s without IMU" in text
    assert json.loads(out.read_text())["intervals"]["accepted"] == 13


def test_truncated_mcap_reports_where_damage_starts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_toy_bag(tmp_path / "bag", ToyBagSpec(frames=6, width=32, height=16))
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    data = (cut / "bag.mcap").read_bytes()
    (cut / "bag.mcap").write_bytes(data[: len(data) - 200])  # the footer and summary are gone
    assert main(["inspect", str(cut)]) == 1
    text = capsys.readouterr().out
    assert "DAMAGED: cannot open bag" in text
    assert "stream scan of" in text and "intact messages" in text and "damage starts at byte" in text


def test_bad_paths_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "missing does not exist" in err
    (tmp_path / "dir").mkdir()
    assert main(["inspect", str(tmp_path / "dir")]) == 2
    assert "without metadata.yaml" in capsys.readouterr().err
