"""The shipped-model recipe (make model): never trains on evaluation seeds, the held-out world or ground truth."""

from __future__ import annotations

from pathlib import Path

import pytest

from dynadepth_core.training.errors import TrainingError
from dynadepth_core.training.recipe import EVAL_SEEDS_FROM, load_recipe, share_threads, train_command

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


def test_a_validation_seed_that_is_also_a_training_seed_is_refused(tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match=r"validation seeds \[50\] of world 'default' are also training"):
        load_recipe(_write(tmp_path, "  - {world: default, seeds: {from: 40, to: 60}, frames: 10}"))
    # another world's seed 50 is another scene
    assert load_recipe(_write(tmp_path, "  - {world: randomized, seeds: {from: 40, to: 60}, frames: 10}"))


def test_every_shipped_recipe_loads() -> None:
    for name in ("ship.yaml", "ship_imu.yaml", "ship_imu_drone.yaml", "ship_imu_lowrate.yaml", "ship_transinit.yaml",
                 "ship_occ.yaml"):
        load_recipe(REPO / "config" / name)


def test_side_by_side_runs_share_the_cores_and_a_single_run_keeps_its_config() -> None:
    assert share_threads(2, cores=2) == 1  # the shipped pair on a 2-core machine: one thread each
    assert share_threads(2, cores=16) == 8
    assert share_threads(3, cores=2) == 1  # never 0 threads
    assert share_threads(1, cores=16) is None  # alone: run.num_threads (0 = all cores)
    bags = {"train": [Path("a")], "val": [Path("b")]}
    cmd = train_command("c.yaml", bags, Path("/nonexistent/run"), 10, threads=1)
    assert cmd[cmd.index("--threads") + 1] == "1"
    assert "--threads" not in train_command("c.yaml", bags, Path("/nonexistent/run"), 10)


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
    # an axis whose stated reference variance (1.0, 25x the residuals) alone covers the residuals: the
    # residual bounds the net's error, so the factor is fitted with the reference error taken as zero
    # (it was 1, the trained variance, until 2026-12-18); a reference of half the residuals' variance counts
    ref = np.where(np.arange(6) == 3, 1.0, 0.0)[None]
    ref = np.where(np.arange(6) == 4, 0.02, ref)
    res = {"r2": np.tile(r2[:, None], (1, 6)), "var_net": np.tile(var_net[:, None], (1, 6)),
           "var_ref": np.tile(ref, (20000, 1))}
    out = calibrate(res)
    assert out["reference_dominates"][3] and not out["reference_dominates"][0]
    assert out["pose_cov_scale"][3] == pytest.approx(4.0, rel=0.05)
    assert out["fraction_within_1sigma_of_net_alone_after"][3] == pytest.approx(0.683, abs=0.02)
    assert out["pose_cov_scale"][0] == pytest.approx(4.0, rel=0.05)
    # ... and leaves the net the other half: 0.02 + k 0.01 = 0.04
    assert not out["reference_dominates"][4] and out["pose_cov_scale"][4] == pytest.approx(2.0, rel=0.1)
    assert out["fraction_within_1sigma_vs_sensors_after"][0] == pytest.approx(0.683, abs=0.02)


def test_no_baseline_trains_only_the_dynadepth_run(tmp_path: Path) -> None:
    """``--no-baseline`` renders and trains the DynaDepth run alone (real synth bags, real training steps)."""
    from dynadepth_core.training.recipe import main, run_finished

    config = tmp_path / "train.yaml"  # the shipped config without the loss compile (~45 s of a 2-step run)
    text = (REPO / "config" / "train_cpu.yaml").read_text()
    assert "compile_losses: true" in text
    config.write_text(text.replace("compile_losses: true", "compile_losses: false"))
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text("train:\n  - {world: default, seeds: [1], frames: 8}\n"
                      "val:\n  - {world: default, seeds: [50], frames: 6}\n"
                      f"dynadepth_config: {config}\nbaseline_config: config/train_cpu_vision_only.yaml\n"
                      "max_steps: 2\n")
    out = tmp_path / "out"
    assert main(["--recipe", str(recipe), "--out", str(out), "--stage", "train", "--no-baseline"]) == 0
    assert run_finished(out / "run_dynadepth", 2)
    assert not (out / "run_baseline").exists()
    assert (out / "data" / "train_default_s1.done").exists() and (out / "data" / "val_default_s50.done").exists()


def test_a_finetune_entry_trains_on_from_the_run_and_is_what_ships(tmp_path: Path) -> None:
    """``finetune: {config, steps}``: after the run, ``steps`` more from its weights under the other config
    (real synth bags and training steps); the calibrate and ship stages then take the fine-tune's run."""
    import json

    from dynadepth_core.training.recipe import dynadepth_steps, load_recipe, main, recipe_runs, run_finished

    config = tmp_path / "train.yaml"
    text = (REPO / "config" / "train_cpu.yaml").read_text()
    config.write_text(text.replace("compile_losses: true", "compile_losses: false"))
    tuned = tmp_path / "tuned.yaml"
    tuned.write_text(config.read_text().replace("occlusion_invariance: 0.0", "occlusion_invariance: 0.1"))
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text("train:\n  - {world: default, seeds: [1], frames: 8}\n"
                      "val:\n  - {world: default, seeds: [50], frames: 6}\n"
                      f"dynadepth_config: {config}\nbaseline_config: null\nmax_steps: 2\n"
                      f"finetune: {{config: {tuned}, steps: 1}}\n")
    r = load_recipe(recipe)
    out = tmp_path / "out"
    runs = recipe_runs(r, out)
    assert dynadepth_steps(r) == 3 and runs["dynadepth"].name == "run_dynadepth_finetune"
    assert main(["--recipe", str(recipe), "--out", str(out), "--stage", "train"]) == 0
    assert run_finished(out / "run_dynadepth", 2) and run_finished(runs["dynadepth"], 3)
    info = json.loads((runs["dynadepth"] / "run.json").read_text())
    assert "--init-from" in info["command"] and str(out / "run_dynadepth") in info["command"]
    assert "occlusion_invariance: 0.1" in (runs["dynadepth"] / "config.yaml").read_text()
    # a finished recipe is not trained again (the stage only checks the runs)
    assert main(["--recipe", str(recipe), "--out", str(out), "--stage", "train"]) == 0
    assert json.loads((runs["dynadepth"] / "run.json").read_text())["wall_time_s"] == info["wall_time_s"]
    bad = tmp_path / "bad.yaml"
    bad.write_text(recipe.read_text().replace("steps: 1", "steps: 0"))
    with pytest.raises(TrainingError, match="finetune must be"):
        load_recipe(bad)


def test_level_validation_drives_have_a_size_of_their_own_and_are_checked(tmp_path: Path) -> None:
    from dynadepth_core.training.recipe import load_recipe

    base = _write(tmp_path, "  - {world: default, seeds: [1], frames: 10}").read_text()
    path = tmp_path / "level.yaml"
    path.write_text(base + "level_val:\n  - {world: default, seeds: [50, 51], frames: 60, width: 640, height: 192}\n")
    r = load_recipe(path)
    assert r.level_val[0].names("level") == ["level_default_s50_640x192", "level_default_s51_640x192"]
    assert r.val[0].names("val") == ["val_default_s50"]  # the recipe's own size: no suffix
    path.write_text(base + "level_val:\n  - {world: default, seeds: [1], frames: 60}\n")
    with pytest.raises(TrainingError, match="also training seeds"):
        load_recipe(path)
    path.write_text(base + "level_val:\n  - {world: default, seeds: [50], frames: 60, width: 640}\n")
    with pytest.raises(TrainingError, match="both width and height"):
        load_recipe(path)
