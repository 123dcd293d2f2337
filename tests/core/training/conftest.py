"""Fixtures of the training tests: one tiny synthetic bag per session and a tiny model config."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

TINY_H, TINY_W = 64, 128


def tiny_config_dict(**sections: dict[str, Any]) -> dict[str, Any]:
    """A training config for a ~60k-parameter model at 128x64 (fast enough for unit tests)."""
    cfg: dict[str, Any] = {
        "model": {
            "encoder_width": 0.125,
            "pose_encoder_width": 0.125,
            "decoder_width": 0.25,
            "height": TINY_H,
            "width": TINY_W,
            "scales": [0],
            "vg_net": "shared",
        },
        "data": {"color_jitter": True},
        "method": {"velocity_source": "gnss", "gnss_velocity": "vehicle"},
        "optim": {"lr": 1e-3, "batch_size": 2, "max_steps": 6, "decay_at": 0.5},
        "run": {"precision": "fp32", "num_threads": 1, "log_every": 1, "checkpoint_every": 3, "val_every": 0},
    }
    for name, values in sections.items():
        cfg.setdefault(name, {}).update(values)
    return cfg


@pytest.fixture(scope="session")
def tiny_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 10-frame synthetic drive at 128x64 with IMU, GT depth and GT odometry."""
    out = tmp_path_factory.mktemp("bags") / "tiny"
    cmd = [
        sys.executable,
        "-m",
        "dynadepth_core.cli.main",
        "synth",
        "--out",
        str(out),
        "--seed",
        "3",
        "--frames",
        "10",
        "--width",
        str(TINY_W),
        "--height",
        str(TINY_H),
        "--workers",
        "1",
        "--supersample",
        "1",
    ]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    return out


@pytest.fixture(scope="session")
def tiny_datasets(tiny_bag: Path) -> tuple[Any, Any]:
    """(cached training set without GT depth, cached validation set with it) of the tiny bag."""
    from dynadepth_core.training.data import CachedDataset, open_bag_dataset

    base = open_bag_dataset([tiny_bag], TINY_H, TINY_W)
    return (CachedDataset(base, drop_gt_depth=True, show_progress=False), CachedDataset(base, show_progress=False))
