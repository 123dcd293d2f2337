"""The shipped-model recipe (make model): never trains on evaluation seeds, the held-out world or ground truth."""

from __future__ import annotations

from pathlib import Path

import pytest

from dynadepth_core.training.errors import TrainingError
from dynadepth_core.training.recipe import EVAL_SEEDS_FROM, load_recipe

REPO = Path(__file__).resolve().parents[3]


def _write(tmp: Path, train: str, config: str = "config/train_cpu.yaml") -> Path:
    p = tmp / "recipe.yaml"
    p.write_text(f"train:\n{train}\nval:\n  - {{world: default, seeds: [50], frames: 10}}\n"
                 f"dynadepth_config: {config}\nbaseline_config: null\nmax_steps: 10\n")
    return p


def test_shipped_recipe_trains_only_on_training_worlds_and_seeds() -> None:
    r = load_recipe(REPO / "config" / "ship.yaml")
    for ds in r.train + r.val:
        assert ds.world in ("default", "randomized")
        assert all(s < EVAL_SEEDS_FROM for s in ds.seeds)
    assert r.baseline_config is not None  # the vision-only baseline gets the same data and budget


def test_the_heldout_world_is_refused(tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match="heldout"):
        load_recipe(_write(tmp_path, "  - {world: heldout, seeds: [1], frames: 10}"))


def test_evaluation_seeds_are_refused(tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match="reserved for evaluation"):
        load_recipe(_write(tmp_path, "  - {world: randomized, seeds: [3, 100], frames: 10}"))


def test_an_oracle_config_cannot_be_shipped(tmp_path: Path) -> None:
    oracle = str(REPO / "config" / "train_cpu_oracle.yaml")
    path = _write(tmp_path, "  - {world: default, seeds: [1], frames: 10}", oracle)
    with pytest.raises(TrainingError, match="gnss or imu"):
        load_recipe(path)
