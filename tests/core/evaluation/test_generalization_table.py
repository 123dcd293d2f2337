"""benchmarks/eval_generalization.py: the commands it runs and the old-vs-new table it builds from eval JSONs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from benchmarks import eval_generalization as gen


def _summary(abs_rel: float, scaled: float, scale: float, scan: bool = False) -> dict[str, Any]:
    row = {"abs_rel": abs_rel, "sq_rel": 0.1, "rmse": 2.0, "rmse_log": 0.1, "a1": 0.9, "a2": 0.95, "a3": 0.99}
    depth = {"median_scaled": {**row, "abs_rel": scaled}, "metric": row, "scale_ratio": {"mean": scale, "std": 0.02}}
    out: dict[str, Any] = {"depth": depth}
    if scan:
        out["depth_by_gt"] = {"png": depth, "velodyne": depth}
    return out


def test_table_has_targets_and_both_models() -> None:
    results = {
        "old": {"default_s100": _summary(0.084, 0.074, 0.984), "default_s101": _summary(0.086, 0.08, 0.98),
                "heldout_s100": _summary(0.40, 0.35, 0.7), "kitti": _summary(0.209, 0.186, 1.308, scan=True)},
        "new": {"default_s100": _summary(0.09, 0.08, 1.0), "kitti": _summary(0.15, 0.12, 1.05, scan=True)},
    }
    md = gen.build_tables(results, ["old", "new"])
    lines = md.splitlines()
    assert lines[0] == "| test data | figure | target | old | new |"
    default = next(line for line in lines if line.startswith("| default world"))
    assert "(100, 101)" in default and "≤ 0.10" in default and "0.085 (0.084 / 0.086)" in default
    assert "| 0.090 |" in default  # the new model has one seed only
    kitti = [line for line in lines if "real KITTI" in line or "metric scale ratio" in line]
    assert "| 0.186 | 0.120 |" in kitti[0] and "0.85–1.15" in kitti[1] and "| 1.308 | 1.050 |" in kitti[1]
    held = next(line for line in lines if line.startswith("| held-out"))
    assert held.endswith("| 0.400 | – |")  # not run for the new model: a dash, not a crash
    assert any("kitti (raw Velodyne scan)" in line for line in lines)


def test_dry_run_lists_synth_and_eval_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    real = tmp_path / "real"
    (real / "kitti_frame_fullres").mkdir(parents=True)
    assert gen.main(["--checkpoints", "a.pt", "b.pt", "--out-dir", str(tmp_path / "out"), "--default-seeds", "100",
                     "--heldout-seeds", "101", "--real-data", str(real), "--dry-run"]) == 0
    cmds = [line[2:] for line in capsys.readouterr().err.splitlines() if line.startswith("$ ")]
    assert sum(c.startswith("dynadepth synth") for c in cmds) == 2
    assert any("--world heldout --seed 101 --frames 40" in c for c in cmds)
    evals = [c for c in cmds if c.startswith("dynadepth eval")]
    assert len(evals) == 6  # 2 checkpoints x (default, held-out, KITTI)
    assert sum("--gt-png" in c and "--velodyne" in c for c in evals) == 2
