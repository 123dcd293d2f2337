"""Two-process torchrun (gloo) training keeps the parameters identical on both ranks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import torch

WORKER = Path(__file__).resolve().parent / "ddp_worker.py"


def test_two_process_gloo_run_keeps_ranks_identical(tmp_path: Path, tiny_bag: Path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        str(WORKER),
        str(tiny_bag),
        str(tmp_path),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    init = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert init["meta"]["world_size"] == 2 and init["meta"]["step"] == 2
    for k in r0:
        assert torch.equal(r0[k], r1[k]), k
    # the parameters did move (the test would pass trivially without training)
    model_cfg = init["model_config"]
    from dynadepth_core.nets import ModelConfig, build_model

    torch.manual_seed(0)
    fresh = dict(build_model(ModelConfig.from_dict(model_cfg)).named_parameters())
    assert len(r0) == len(fresh) and any(not torch.equal(fresh[k], r0[k]) for k in r0)
    for k in r0:  # rank 0's checkpoint holds the same parameters
        assert torch.equal(init["model_state"][k], r0[k]), k
    assert (tmp_path / "run" / "metrics.csv").exists() and not (tmp_path / "run1").exists()
