"""The one-command recipe that reproduces the shipped models (issue #18 point 5, issue #14 point 4).

    python -m dynadepth_core.training.recipe --recipe config/ship.yaml [--out runs/ship] [--stage all] [--no-baseline]
    make model        # the same, with the defaults

Stages, each resumable (a stage whose output is complete is skipped; training uses ``--resume``):

1. ``data``: render every drive of the recipe with ``dynadepth synth`` (training and validation
   seeds; evaluation seeds >= 100 are never rendered here: a test checks it, and that the
   held-out world family is never used for training).
2. ``train``: ``dynadepth train`` for DynaDepth and for the vision-only baseline on the same bags,
   schedule and budget (run side by side when ``parallel: true``: an equal share of the cores each,
   one torch thread per run on a 2-core machine); with a ``finetune: {config, steps}`` entry, then
   ``steps`` more DynaDepth steps from the trained run's weights under another training config
   (``--init-from``; the run ``run_dynadepth_finetune``, all the cores), and that run is the one calibrated
   and shipped.
3. ``calibrate``: the depth net's level and the per-axis pose-net covariance, both from sensors only
   (``training.calibration``: the IMU propagated from the GNSS speed), on the validation bags, stored in
   the model (``depth_scale``, ``pose_cov_scale``).
4. ``ship``: export both into ``dynadepth_core/models/`` with their model cards (command, data,
   wall time, velocity source, mean Kalman gain).

No ground truth is read for training: the recipe's DynaDepth config must use ``velocity_source``
``gnss`` or ``imu`` (checked); GT depth of the validation bags is used only for the validation
columns and model cards.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dynadepth_core.files import read_yaml_mapping, write_text_atomic
from dynadepth_core.training.errors import TrainingError

REPO = Path(__file__).resolve().parents[2]
TRAIN_WORLDS = ("default", "randomized")
"""World families a recipe may train on; ``heldout`` is for evaluation only (docs/SYNTHETIC.md)."""
EVAL_SEEDS_FROM = 100
"""Seeds >= this are reserved for evaluation drives."""


@dataclass(frozen=True)
class DriveSet:
    """Drives of one world family: ``seeds``, ``frames`` each, extra ``synth`` flags, and a size of their own
    (``width`` x ``height``; None = the recipe's)."""

    world: str
    seeds: tuple[int, ...]
    frames: int
    extra: tuple[str, ...] = ()
    width: int | None = None
    height: int | None = None

    def names(self, role: str) -> list[str]:
        """Bag directory names (``train_default_s1`` ...; ``level_default_s50_640x192`` with a size of its own)."""
        size = f"_{self.width}x{self.height}" if self.width else ""
        return [f"{role}_{self.world}_s{s}{size}" for s in self.seeds]


@dataclass
class Recipe:
    """A parsed recipe YAML (see ``config/ship.yaml``)."""

    width: int
    height: int
    train: list[DriveSet]
    val: list[DriveSet]
    dynadepth_config: str
    baseline_config: str | None
    max_steps: int
    parallel: bool = True
    render_workers: int = 1
    model_name: str = "dynadepth_default"
    baseline_name: str = "vision_only"
    finetune_config: str | None = None
    finetune_steps: int = 0
    level_val: list[DriveSet] = field(default_factory=list)
    source: str = ""
    raw: dict[str, Any] = field(default_factory=dict)


def _drive_sets(items: Any, where: str) -> list[DriveSet]:
    if not isinstance(items, list) or not items:
        raise TrainingError(f"{where} must be a non-empty list of {{world, seeds, frames}} entries")
    out = []
    for i, it in enumerate(items):
        if not isinstance(it, dict) or not {"world", "seeds", "frames"} <= set(it):
            raise TrainingError(f"{where}[{i}] needs world, seeds and frames (got {it!r})")
        seeds = it["seeds"]
        if isinstance(seeds, dict):  # {from: a, to: b} inclusive
            seeds = list(range(int(seeds["from"]), int(seeds["to"]) + 1))
        if ("width" in it) != ("height" in it):
            raise TrainingError(f"{where}[{i}]: give both width and height (or neither: the recipe's)")
        out.append(DriveSet(str(it["world"]), tuple(int(s) for s in seeds), int(it["frames"]),
                            tuple(str(x) for x in it.get("extra", [])),
                            int(it["width"]) if "width" in it else None, int(it["height"]) if "height" in it else None))
    return out


def load_recipe(path: str | Path) -> Recipe:
    """Read and check a recipe YAML (one-line errors naming the key)."""
    raw = read_yaml_mapping(Path(path), "training recipe", TrainingError)
    known = {"width", "height", "train", "val", "dynadepth_config", "baseline_config", "max_steps", "parallel",
             "render_workers", "model_name", "baseline_name", "finetune", "level_val"}
    unknown = set(raw) - known
    if unknown:
        raise TrainingError(f"{path}: unknown recipe key(s) {sorted(unknown)}; known: {sorted(known)}")
    finetune = raw.get("finetune")
    if finetune is not None and (not isinstance(finetune, dict) or set(finetune) != {"config", "steps"}
                                 or int(finetune["steps"]) < 1):
        raise TrainingError(f"{path}: finetune must be {{config: TRAIN.yaml, steps: N >= 1}}, got {finetune!r}")
    r = Recipe(
        width=int(raw.get("width", 320)), height=int(raw.get("height", 96)),
        train=_drive_sets(raw.get("train"), "train"), val=_drive_sets(raw.get("val"), "val"),
        dynadepth_config=str(raw["dynadepth_config"]), baseline_config=raw.get("baseline_config"),
        max_steps=int(raw["max_steps"]), parallel=bool(raw.get("parallel", True)),
        render_workers=int(raw.get("render_workers", 1)),
        model_name=str(raw.get("model_name", "dynadepth_default")),
        baseline_name=str(raw.get("baseline_name", "vision_only")),
        finetune_config=None if finetune is None else str(finetune["config"]),
        finetune_steps=0 if finetune is None else int(finetune["steps"]),
        level_val=_drive_sets(raw["level_val"], "level_val") if "level_val" in raw else [], source=str(path), raw=raw,
    )
    check_recipe(r)
    return r


def check_recipe(r: Recipe) -> None:
    """Training never sees evaluation seeds or the held-out family, nor ground-truth velocity; validation
    never sees a training seed's scene."""
    from dynadepth_core.training.config import load_config

    for ds in r.train + r.val + r.level_val:
        if ds.world not in TRAIN_WORLDS:
            raise TrainingError(
                f"world {ds.world!r} may not be used for training or validation (only {TRAIN_WORLDS}); "
                "the 'heldout' family is for generalization tests only"
            )
        bad = [s for s in ds.seeds if s >= EVAL_SEEDS_FROM]
        if bad:
            raise TrainingError(f"seeds {bad} are reserved for evaluation (>= {EVAL_SEEDS_FROM}): use smaller seeds")
    trained = {(ds.world, s) for ds in r.train for s in ds.seeds}
    for ds in r.val + r.level_val:
        overlap = sorted(s for s in ds.seeds if (ds.world, s) in trained)
        if overlap:  # a seed renders the same scene: validation would select and calibrate on a training drive
            raise TrainingError(
                f"validation seeds {overlap} of world {ds.world!r} are also training seeds: the same seed renders "
                "the same scene, so model selection and the covariance calibration would see training data; "
                "pick validation seeds outside the training range (and below "
                f"{EVAL_SEEDS_FROM})")
    for config in (r.dynadepth_config, r.finetune_config):
        if config is None:
            continue
        cfg = load_config(repo_path(config))
        if cfg.uses_imu and cfg.method.velocity_source not in ("gnss", "imu"):
            raise TrainingError(
                f"{config}: a shipped model's velocity_source must be gnss or imu, not "
                f"{cfg.method.velocity_source!r} (ground truth is for upper-bound rows only)"
            )


def repo_path(path: str | Path) -> Path:
    """A recipe's path: absolute as given, else relative to the repository."""
    return Path(path) if Path(path).is_absolute() else REPO / path


def dynadepth_steps(r: Recipe) -> int:
    """The steps of the DynaDepth run that is shipped (the fine-tune's end when there is one)."""
    return r.max_steps + r.finetune_steps


def recipe_runs(r: Recipe, out: Path) -> dict[str, Path]:
    """Run directories: ``dynadepth`` (the one calibrated and shipped), ``dynadepth_base`` when a fine-tune
    follows it, ``baseline``."""
    runs = {"dynadepth": out / "run_dynadepth"}
    if r.finetune_config:
        runs = {"dynadepth": out / "run_dynadepth_finetune", "dynadepth_base": out / "run_dynadepth"}
    if r.baseline_config:
        runs["baseline"] = out / "run_baseline"
    return runs


def _run(cmd: list[str]) -> None:
    print("+", shlex.join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def _dynadepth() -> list[str]:
    return [sys.executable, "-m", "dynadepth_core.cli.main"]


def render(r: Recipe, data_dir: Path) -> dict[str, list[Path]]:
    """Render every drive that is not complete yet (``.done`` marker written after the bag)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    out: dict[str, list[Path]] = {"train": [], "val": [], "level": []}
    for role, sets in (("train", r.train), ("val", r.val), ("level", r.level_val)):
        for ds in sets:
            for name, seed in zip(ds.names(role), ds.seeds):
                bag = data_dir / name
                out[role].append(bag)
                if (data_dir / f"{name}.done").exists():
                    continue
                cmd = [*_dynadepth(), "synth", "--world", ds.world, "--out", str(bag), "--seed", str(seed),
                       "--frames", str(ds.frames), "--width", str(ds.width or r.width),
                       "--height", str(ds.height or r.height),
                       "--workers", str(r.render_workers), "--overwrite", *ds.extra]
                _run(cmd)
                write_text_atomic(data_dir / f"{name}.done", shlex.join(cmd) + "\n")
    return out


def train_command(config: str | Path, bags: dict[str, list[Path]], run_dir: Path, max_steps: int,
                  threads: int | None = None) -> list[str]:
    """``dynadepth train`` of one run on the recipe's bags (``--resume`` when a checkpoint exists)."""
    cmd = [*_dynadepth(), "train", "--config", str(config), "--bag", *map(str, bags["train"]),
           "--val-bag", *map(str, bags["val"]), "--out", str(run_dir), "--device", "cpu",
           "--max-steps", str(max_steps), "--quiet"]
    if threads is not None:
        cmd += ["--threads", str(threads)]
    if (run_dir / "checkpoints" / "last.pt").exists():
        cmd.append("--resume")
    return cmd


def share_threads(runs: int, cores: int | None = None) -> int | None:
    """Torch threads per run when ``runs`` trainings share the machine's cores at once: an equal
    share (at least 1), so side-by-side runs never oversubscribe; None (the config's own setting)
    for a single run."""
    if runs <= 1:
        return None
    return max(1, (cores if cores is not None else (os.cpu_count() or 1)) // runs)


def run_finished(run_dir: Path, max_steps: int) -> bool:
    """True when ``run_dir/run.json`` says the run reached ``max_steps``."""
    info = run_dir / "run.json"
    if not info.exists():
        return False
    try:
        return int(json.loads(info.read_text()).get("step", 0)) >= max_steps
    except (ValueError, json.JSONDecodeError):
        return False


def run_trainings(jobs: dict[str, tuple[list[str], Path]], parallel: bool = True) -> None:
    """Run ``name -> (command, run_dir)`` (all at once when ``parallel``), each logging to
    ``run_dir/train.log``; raises :class:`TrainingError` naming the failed run."""
    procs: list[tuple[str, subprocess.Popen[bytes], Any]] = []
    for name, (cmd, run_dir) in jobs.items():
        run_dir.mkdir(parents=True, exist_ok=True)
        print("+", shlex.join(cmd), f"> {run_dir / 'train.log'}", flush=True)
        log = open(run_dir / "train.log", "a")  # kept open for the child
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        procs.append((name, p, log))
        if not parallel:
            p.wait()
    for name, p, log in procs:
        rc = p.wait()
        log.close()
        if rc != 0:
            raise TrainingError(f"training {name} failed (exit {rc}); see {jobs[name][1] / 'train.log'}; "
                                "re-run the same command to resume")


def train_all(r: Recipe, bags: dict[str, list[Path]], out: Path) -> dict[str, Path]:
    """Train DynaDepth and the baseline (side by side when ``parallel``), then the fine-tune; resumable."""
    dirs = recipe_runs(r, out)
    runs = {"dynadepth": (r.dynadepth_config, dirs.get("dynadepth_base", dirs["dynadepth"]))}
    if r.baseline_config:
        runs["baseline"] = (r.baseline_config, dirs["baseline"])
    todo = {key: v for key, v in runs.items() if not run_finished(v[1], r.max_steps)}
    # the share of all the recipe's runs, also when one of them already finished: a resumed run keeps
    # the thread count (and so the floating-point reduction order) it started with
    threads = share_threads(len(runs)) if r.parallel else None
    run_trainings({key: (train_command(config, bags, run_dir, r.max_steps, threads), run_dir)
                   for key, (config, run_dir) in todo.items()}, r.parallel)
    if r.finetune_config and not run_finished(dirs["dynadepth"], dynadepth_steps(r)):
        cmd = train_command(r.finetune_config, bags, dirs["dynadepth"], dynadepth_steps(r))  # as given, like the run's
        if "--resume" not in cmd:
            cmd += ["--init-from", str(dirs["dynadepth_base"] / "checkpoints" / "last.pt")]
        run_trainings({"finetune": (cmd, dirs["dynadepth"])})
    return dirs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipe", default=str(REPO / "config" / "ship.yaml"), help="recipe YAML")
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "ship", help="data and run directory")
    parser.add_argument("--stage", choices=("all", "data", "train", "calibrate", "ship"), default="all")
    parser.add_argument("--models-dir", type=Path, default=None, help="where to ship (default dynadepth_core/models)")
    parser.add_argument("--no-baseline", action="store_true",
                        help="train, calibrate and ship the DynaDepth model only (the vision-only baseline is neither "
                             "trained nor shipped; the shipped one stays); the DynaDepth run then has all the cores")
    args = parser.parse_args(argv)
    try:
        r = load_recipe(args.recipe)
        if args.no_baseline:
            r.baseline_config = None
        t0 = time.time()
        bags = render(r, args.out / "data")
        t_data = time.time() - t0
        if args.stage == "data":
            return 0
        runs = train_all(r, bags, args.out) if args.stage in ("all", "train") else recipe_runs(r, args.out)
        if args.stage == "train":
            return 0
        from dynadepth_core.training.calibration import calibrate_run
        from dynadepth_core.training.config import load_config

        if args.stage in ("all", "calibrate"):
            if load_config(repo_path(r.finetune_config or r.dynadepth_config)).method.velocity_source == "gnss":
                calibrate_run(runs["dynadepth"], bags["val"], level_bags=bags["level"] or None)
            else:  # the sensor reference needs a speed sensor; imu models keep their learned covariance
                print("recipe: no covariance calibration without a GNSS speed reference (velocity_source imu)")
        if args.stage in ("all", "ship"):
            from dynadepth_core.training.ship import MODELS_DIR, ship_run

            models = args.models_dir or MODELS_DIR
            data = {
                "generator": "dynadepth synth (dynadepth_core/data/synthetic)",
                "recipe": r.raw, "recipe_file": r.source,
                "command": "python -m dynadepth_core.training.recipe " + shlex.join(argv or sys.argv[1:]),
                "render_wall_time_s_this_invocation": round(t_data, 1),
                "repository_commit": _commit(),
                "train_bags": [b.name for b in bags["train"]], "val_bags": [b.name for b in bags["val"]],
                "depth_level_bags": [b.name for b in bags["level"]],
                "evaluation_seeds_never_trained_on": f">= {EVAL_SEEDS_FROM}; world 'heldout' never trained on",
            }
            base = runs.get("dynadepth_base")
            if base is not None and (base / "run.json").exists():  # the fine-tune's start, for the model card
                data["finetune_of"] = {"run": str(base), **json.loads((base / "run.json").read_text())}
            if not run_finished(runs["dynadepth"], dynadepth_steps(r)):
                raise TrainingError(f"{runs['dynadepth']} has not reached {dynadepth_steps(r)} steps: run the train "
                                    "stage")
            ship_run(runs["dynadepth"], r.model_name, data, checkpoint="checkpoints/calibrated.pt"
                     if (runs["dynadepth"] / "checkpoints" / "calibrated.pt").exists() else "checkpoints/last.pt",
                     models_dir=models)
            if "baseline" in runs and run_finished(runs["baseline"], r.max_steps):
                ship_run(runs["baseline"], r.baseline_name, data, models_dir=models)
            elif "baseline" in runs and r.baseline_config:
                print(f"recipe: the baseline run in {runs['baseline']} has not finished: not shipped")
    except (TrainingError, subprocess.CalledProcessError) as err:
        print(f"recipe: error: {err}", file=sys.stderr)
        return 2
    return 0


def _commit() -> str | None:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True, env={**os.environ, "GIT_OPTIONAL_LOCKS": "0"}).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


if __name__ == "__main__":
    raise SystemExit(main())
