"""Run-time estimator policy (moved out of the node): checkpoint fallback, thread policy, warm-up."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

import dynadepth_core.training.checkpoint as checkpoint_mod
from dynadepth_core.estimator.config import RANDOM_CHECKPOINT, EstimatorConfig
from dynadepth_core.estimator.runtime import (
    apply_thread_policy,
    build_runtime_estimator,
    resolve_threads,
    with_checkpoint_fallback,
)


def test_missing_shipped_model_falls_back_to_random_loudly(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(checkpoint_mod, "default_checkpoint_path", lambda: tmp_path / "absent.pt")
    config, error = with_checkpoint_fallback(EstimatorConfig())
    assert config.checkpoint == RANDOM_CHECKPOINT and error is not None and "UNTRAINED" in error
    explicit = EstimatorConfig(checkpoint=RANDOM_CHECKPOINT)
    assert with_checkpoint_fallback(explicit) == (explicit, None)  # an explicit choice is kept, silently


def test_threads_auto_leaves_one_core(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: set(range(8)))
    assert (resolve_threads(0), resolve_threads(3)) == (7, 3)
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0})
    assert resolve_threads(0) == 1
    before = torch.get_num_threads()
    try:
        assert apply_thread_policy(1) == 1 == torch.get_num_threads()
    finally:
        torch.set_num_threads(before)


def test_build_runs_the_warm_up_and_leaves_the_filter_untouched() -> None:
    built = build_runtime_estimator(EstimatorConfig(checkpoint=RANDOM_CHECKPOINT, input_size=(64, 96),
                                                    backend="eager", precision="fp32"), threads=1)
    assert built.errors == [] and built.notes == [] and built.threads == 1
    assert built.model_description == RANDOM_CHECKPOINT
    stats = built.estimator.stats
    assert stats.frames_in == 0 and stats.frames_processed == 0  # warm-up is not a frame
