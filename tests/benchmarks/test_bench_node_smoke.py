"""The node benchmark runs end to end (short) and run_all turns its JSON into the summary table.

Not a timing test: it checks that the benchmark still measures what docs/PERFORMANCE.md says it does
(the optimised default path, frames received, no IMU lost), so the published figures stay reproducible.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

pytestmark = pytest.mark.xdist_group("node_dds")  # one DDS-heavy group at a time on 2 cores


def test_bench_node_short_run_and_summary(tmp_path: Path) -> None:
    out = tmp_path / "node.json"
    cmd = [sys.executable, "-m", "benchmarks.bench_node", "--seconds", "3", "--warmup", "3",
           "--configs", "cpu:fp32:eager", "cpu:auto", "--out", str(out)]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    base, fast = rows
    assert (base["precision_used"], base["backend_used"]) == ("fp32", "eager")
    # backend auto on the CPU: the frozen graph for bf16 (AMX / avx512_bf16 CPUs), ONNX Runtime for fp32
    assert fast["backend_used"] == {"bf16": "jit", "fp32": "onnxruntime"}[fast["precision_used"]]
    assert fast["torch_threads"] is not None and fast["torch_threads"] >= 1
    for row in rows:
        assert row["frames_received"] > 0
        assert row["imu_received_by_node"] == row["imu_published"] > 0  # reliable IMU: nothing lost
        assert row["nets_mean_ms"] > 0 and row["latency_p50_ms"] > 0
        assert 0 < row["node_cores_used"] <= 8  # CPU time of the node process / wall time
    assert base["ratio_vs_fp32"] == 1.0 and fast["ratio_vs_fp32"] > 0
    summary = subprocess.run([sys.executable, "-m", "benchmarks.run_all", "--collect-only", "--out-dir", str(tmp_path)],
                             cwd=REPO, capture_output=True, text=True, timeout=120)
    assert summary.returncode == 0, summary.stderr[-2000:]
    table = (tmp_path / "summary.md").read_text()
    assert ("cpu 320x96 auto->bf16:jit camera 30 Hz" in table) or ("cpu 320x96 auto->fp32:onnxruntime" in table)


def test_run_all_writes_every_json_into_its_out_dir(tmp_path: Path) -> None:
    """``--out-dir`` holds each section's JSON (a quick run must not overwrite out/bench/)."""
    default = REPO / "out" / "bench" / "ekf.json"
    before = default.stat().st_mtime_ns if default.exists() else None
    proc = subprocess.run([sys.executable, "-m", "benchmarks.run_all", "--quick", "--only", "ekf",
                           "--out-dir", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert json.loads((tmp_path / "ekf.json").read_text())
    assert (default.stat().st_mtime_ns if default.exists() else None) == before
    assert "ekf.json" in (tmp_path / "summary.md").read_text()
