"""bench_training runs the old (08b8010) and the new trainer side by side (tiny, short) and reports both.

Not a timing test: it checks the benchmark measures what docs/PERFORMANCE.md says (each tree's own
code, the requested vs the precision really run, samples/s and the ratio), so the figures stay
reproducible.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dynadepth_core.training.distributed import cpu_has_native_bf16
from tests.conftest import REPO

REF = "08b8010"


def test_bench_training_old_vs_new(tmp_path: Path) -> None:
    if subprocess.run(["git", "cat-file", "-e", f"{REF}^{{commit}}"], cwd=REPO, capture_output=True).returncode:
        pytest.skip(f"commit {REF} is not in this clone (shallow?); fetch the history to compare against it")
    bag = tmp_path / "bag"
    subprocess.run([sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--out", str(bag), "--seed", "3",
                    "--frames", "10", "--width", "128", "--height", "64", "--workers", "1", "--supersample", "1"],
                   cwd=REPO, check=True, capture_output=True, timeout=300)
    out = tmp_path / "training.json"
    cmd = [sys.executable, "-m", "benchmarks.bench_training", "--bag", str(bag), "--cases", "old:fp32", "new:bf16",
           "--steps", "1", "--rounds", "1", "--height", "64", "--width", "128", "--no-compile", "--out", str(out),
           "--interleave", "2", "--turn-steps", "2"]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads(out.read_text())
    old, new = result["rows"]
    assert (old["variant"], new["variant"]) == ("old:fp32", "new:bf16") and result["ref"] == REF
    assert old["precision_run"] == "fp32"
    assert new["precision_run"] == ("bf16" if cpu_has_native_bf16() else "fp32")
    for row in (old, new):
        assert row["samples_per_s"] > 0 and row["torch_threads"] == 1 and len(row["losses"]) == 1
    assert old["ratio"] == 1.0 and new["ratio"] > 0
    assert old["round_ratios"] == [1.0] and new["median_round_ratio"] == pytest.approx(new["ratio"])
    assert isinstance(result["load_average_1min_end"], float)
    inter = result["interleaved"]  # both workers alive, two turns of two steps each
    assert set(inter) == {"old:fp32", "new:bf16"} and inter["old:fp32"]["median_turn_ratio"] == 1.0
    assert len(inter["new:bf16"]["step_s"]) == 2 and inter["new:bf16"]["median_turn_ratio"] > 0
    assert all(isinstance(x, float) for x in inter["new:bf16"]["load_1min"])


def test_bench_training_rejects_a_bad_case() -> None:
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench_training", "--cases", "mine:fp32"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "TREE:PRECISION" in proc.stderr
    from benchmarks.bench_training import parse_case

    assert parse_case("old:bf16", 1) == ("old", "bf16", 1)  # --threads when the case names none
    assert parse_case("new:fp32:0", 1) == ("new", "fp32", 0)  # 0 = torch's default (all cores)
    for bad in ("new:fp32:two", "new", "old:bf16:1:2"):
        with pytest.raises(SystemExit, match="TREE:PRECISION"):
            parse_case(bad, 1)
