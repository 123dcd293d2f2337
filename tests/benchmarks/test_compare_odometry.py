"""benchmarks.compare_odometry: figures from eval_odometry JSON blocks, group means per degradation, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.compare_odometry import build_table, degrade_of, figures, main


def _drive(fused_m: float, depth: float | None = 0.1) -> dict:
    ego = {"fused": {"rpe_trans_m": fused_m, "gt_step_m": 1.0, "drift_ate_pct": 2.0, "nees": 5.0,
                     "within_sigma": {"1sigma": 0.6}},
           "pose_net": {"rpe_trans_m": 0.05, "gt_step_m": 1.0}, "imu": {"rpe_trans_m": None}}
    out = {"ego_motion": ego}
    if depth is not None:
        out["depth"] = {"metric": {"abs_rel": depth}, "scale_ratio": {"mean": 0.98}}
    return out


def test_figures_are_percent_of_the_step_and_none_where_missing() -> None:
    f = figures(_drive(0.02))
    assert f["fused %"] == pytest.approx(2.0) and f["pose_net %"] == pytest.approx(5.0)
    assert f["imu %"] is None and f["tracks %"] is None and f["metric AbsRel"] == pytest.approx(0.1)
    assert figures(_drive(0.02, depth=None))["scale"] is None  # an older JSON without the depth block


def test_group_means_are_per_degradation() -> None:
    drives = {"v50": _drive(0.01), "v51": _drive(0.03), "v50_illumination": _drive(0.05), "s100": _drive(0.5)}
    table = build_table({"a": {"drives": drives}, "b": {"drives": {"v50": _drive(0.02)}}}, {"v": "v5"})
    mean = next(line for line in table.splitlines() if line.startswith("| v mean |"))
    assert mean.split("|")[2].strip() == "2.00 / 2.00"  # (1 + 3) / 2 for a; b has v50 only
    ill = next(line for line in table.splitlines() if line.startswith("| v mean (illumination)"))
    assert ill.split("|")[2].strip() == "5.00 / –"
    assert degrade_of("s100_moving-objects") == "moving-objects" and degrade_of("s100") == "none"


def test_cli_names_a_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "a.json"
    good.write_text(json.dumps({"drives": {"v50": _drive(0.01)}}))
    assert main([f"a={good}"]) == 0 and "| v50 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match=r"run benchmarks\.eval_odometry"):
        main([f"a={good}", f"b={tmp_path / 'missing.json'}"])
