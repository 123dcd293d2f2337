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


def test_calibration_factor_matches_a_known_variance() -> None:
    """Residuals drawn with variance 4 x the stated one (no reference noise): the fitted factor is ~4."""
    import numpy as np

    from dynadepth_core.training.calibration import calibrate, fit_scale

    rng = np.random.default_rng(0)
    var_net = np.full(20000, 0.01)
    r2 = rng.normal(0.0, np.sqrt(4 * 0.01), 20000) ** 2
    assert fit_scale(r2, var_net, np.zeros_like(var_net)) == pytest.approx(4.0, rel=0.05)
    # an axis the reference alone explains keeps its trained variance (factor 1)
    res = {"r2": np.tile(r2[:, None], (1, 6)), "var_net": np.tile(var_net[:, None], (1, 6)),
           "var_ref": np.tile(np.where(np.arange(6) == 3, 1.0, 0.0)[None], (20000, 1))}
    out = calibrate(res)
    assert out["pose_cov_scale"][3] == 1.0 and out["reference_dominates"][3]
    assert out["pose_cov_scale"][0] == pytest.approx(4.0, rel=0.05)
    assert out["fraction_within_1sigma_vs_sensors_after"][0] == pytest.approx(0.683, abs=0.02)
