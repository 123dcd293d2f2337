"""The paper's ablations (Table 3: IMU losses and EKF; Table 4: vision degradation) on synthetic data.

``dynadepth ablate`` (:func:`run_ablation`) does, for every variant, with a fixed step budget:

1. data: synthetic drives from ``dynadepth synth`` (clean training drives, degraded training drives
   for Table 4, one held-out test drive of another seed), or the user's bags;
2. train: ``dynadepth train --config VARIANT.yaml`` where the variant's YAML is the base config with
   the ablation switches ``method.use_ekf``, ``method.imu_photo`` (L_photo^IMU),
   ``method.consistency`` (L_photo^cons) and ``method.vg`` (L_vg) set, and ``optim.max_steps`` the
   budget (all IMU terms off = the vision-only, monodepth2-style baseline);
3. evaluate: ``dynadepth eval --checkpoint RUN/model.pt --bag TEST [--degrade KIND] --json``;
4. tables: ``ablation.md`` (the paper's layout: switches, Scale mean ± std, the seven metrics,
   median-scaled as in the paper, plus metric AbsRel) and ``ablation.json``.

Resumable: a variant whose run has ``model.pt`` and ``run.json`` is not retrained (a run with only
``checkpoints/last.pt`` is continued with ``--resume``); an existing result JSON is not re-evaluated;
existing bags are not re-rendered. Each step is a subprocess whose output goes to a log file in the
output folder, so an interrupted ablation loses at most the step in flight.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.metrics import DEPTH_KEYS
from dynadepth_core.files import write_json_atomic, write_text_atomic

__all__ = ["VARIANTS", "AblationOptions", "Variant", "run_ablation", "select_variants", "write_tables"]

Runner = Callable[[list[str], Path], None]
"""Runs one command (argv) with its output appended to a log file; raises on failure."""


VG_SOURCES: dict[str, dict[str, str]] = {
    "vehicle": {"velocity_source": "gnss", "gnss_velocity": "vehicle"},
    "nets": {"velocity_source": "gnss", "gnss_velocity": "nets"},
    "imu": {"velocity_source": "imu"},
    "oracle": {"velocity_source": "oracle"},
}
"""``--vg-source`` -> the ``method`` keys of every IMU variant (``oracle``: upper bound only)."""


@dataclass(frozen=True)
class Variant:
    """One row of Table 3 or 4: the training switches and the degradation of train/test images."""

    name: str
    table: str
    use_ekf: bool
    imu_photo: bool
    consistency: bool
    vg: bool
    degrade: str = "none"

    @property
    def vision_only(self) -> bool:
        """No IMU term: the monodepth2-style baseline."""
        return not (self.imu_photo or self.consistency)

    def method(self) -> dict[str, bool]:
        """The ``method:`` overrides of the training config."""
        return {"use_ekf": self.use_ekf, "imu_photo": self.imu_photo, "consistency": self.consistency, "vg": self.vg}


def _table4(degrade: str, tag: str) -> list[Variant]:
    return [
        Variant(f"t4_{tag}_vision_only", "4", False, False, False, False, degrade),
        Variant(f"t4_{tag}_noekf_novg", "4", False, True, True, False, degrade),
        Variant(f"t4_{tag}_ekf_novg", "4", True, True, True, False, degrade),
        Variant(f"t4_{tag}_full", "4", True, True, True, True, degrade),
    ]


VARIANTS: tuple[Variant, ...] = (
    # Table 3, in the paper's row order (EKF, L_photo^IMU, L_photo^cons, L_vg), plus the vision-only reference
    Variant("t3_ekf_imu", "3", True, True, False, False),
    Variant("t3_ekf_cons", "3", True, False, True, False),
    Variant("t3_ekf_imu_cons", "3", True, True, True, False),
    Variant("t3_full", "3", True, True, True, True),
    Variant("t3_noekf_imu_cons", "3", False, True, True, False),
    Variant("t3_noekf_imu_cons_vg", "3", False, True, True, True),
    Variant("t3_vision_only", "3", False, False, False, False),
    *_table4("illumination", "ic"),
    *_table4("moving-objects", "mo"),
)


@dataclass
class AblationOptions:
    """What to ablate and with which budget (CLI options map 1:1)."""

    out_dir: Path
    config: Path = Path("config/train_cpu.yaml")
    steps: int = 3000
    tables: tuple[str, ...] = ("3", "4")
    variants: tuple[str, ...] = ()
    train_bags: tuple[Path, ...] = ()
    test_bag: Path | None = None
    val_bags: tuple[Path, ...] = ()
    synth_frames: int = 300
    synth_test_frames: int = 100
    synth_train_seeds: tuple[int, ...] = (1, 2)
    synth_test_seed: int = 100
    synth_size: tuple[int, int] | None = None  # (H, W); None = synth's default
    eval_frames: int | None = None
    device: str = "auto"
    vg_source: str = "vehicle"
    extra_train_args: tuple[str, ...] = ()
    python: str = field(default_factory=lambda: sys.executable)


def select_variants(tables: Sequence[str], names: Sequence[str] = ()) -> list[Variant]:
    """The variants of the given tables, or exactly the named ones (unknown names are an error)."""
    if names:
        known = {v.name: v for v in VARIANTS}
        unknown = [n for n in names if n not in known]
        if unknown:
            raise EvaluationError(f"unknown ablation variant(s) {unknown}; known: {', '.join(known)}")
        return [known[n] for n in names]
    bad = [t for t in tables if t not in ("3", "4")]
    if bad:
        raise EvaluationError(f"unknown table(s) {bad}: ablate reproduces Table 3 and Table 4")
    return [v for v in VARIANTS if v.table in tables]


def subprocess_runner(argv: list[str], log: Path) -> None:
    """Default :data:`Runner`: run ``argv``, append its stdout/stderr to ``log``, raise on failure."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a") as handle:
        handle.write(f"$ {' '.join(argv)}\n")
        handle.flush()
        code = subprocess.call(argv, stdout=handle, stderr=subprocess.STDOUT)
    if code != 0:
        raise EvaluationError(f"command failed with exit status {code}: {' '.join(argv)} (see {log})")


class _Plan:
    """Paths and commands of one ablation."""

    def __init__(self, opts: AblationOptions) -> None:
        self.opts = opts
        self.root = opts.out_dir
        self.data = self.root / "data"
        self.logs = self.root / "logs"

    def dynadepth(self, *args: str) -> list[str]:
        return [self.opts.python, "-m", "dynadepth_core", *args]

    def train_bags(self, degrade: str) -> list[Path]:
        if self.opts.train_bags:
            return list(self.opts.train_bags)
        suffix = "" if degrade == "none" else f"_{degrade}"
        return [self.data / f"train_seed{s}{suffix}" for s in self.opts.synth_train_seeds]

    def test_bag(self) -> Path:
        return self.opts.test_bag or self.data / f"test_seed{self.opts.synth_test_seed}"

    def synth_command(self, out: Path, seed: int, frames: int, degrade: str) -> list[str]:
        argv = self.dynadepth("synth", "--out", str(out), "--seed", str(seed), "--frames", str(frames))
        if degrade != "none":
            argv += ["--degrade", degrade]
        if self.opts.synth_size is not None:
            argv += ["--height", str(self.opts.synth_size[0]), "--width", str(self.opts.synth_size[1])]
        return argv


def _ensure_data(plan: _Plan, variants: Sequence[Variant], run: Runner) -> None:
    opts = plan.opts
    if opts.train_bags:
        missing = [str(p) for p in (*opts.train_bags, plan.test_bag()) if not Path(p).exists()]
        if opts.test_bag is None:
            raise EvaluationError("with --train-bag also pass --test-bag (a held-out bag with ground truth)")
        if missing:
            raise EvaluationError(f"bag(s) {missing} do not exist: check --train-bag / --test-bag")
        return
    wanted: dict[Path, list[str]] = {}
    for variant in variants:
        for seed, bag in zip(opts.synth_train_seeds, plan.train_bags(variant.degrade)):
            wanted[bag] = plan.synth_command(bag, seed, opts.synth_frames, variant.degrade)
    if opts.test_bag is None:
        test = plan.test_bag()
        wanted[test] = plan.synth_command(test, opts.synth_test_seed, opts.synth_test_frames, "none")
    elif not Path(opts.test_bag).exists():
        raise EvaluationError(f"test bag {opts.test_bag} does not exist: check --test-bag")
    for bag, argv in wanted.items():
        if not (bag / "metadata.yaml").is_file():  # resumable: a finished bag is kept
            run(argv, plan.logs / f"synth_{bag.name}.log")


def _variant_config(plan: _Plan, variant: Variant) -> Path:
    base_path = plan.opts.config
    try:
        base = yaml.safe_load(Path(base_path).read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise EvaluationError(f"cannot read the base training config {base_path}: {err}") from err
    if not isinstance(base, dict):
        raise EvaluationError(f"{base_path} must hold a mapping of config sections")
    method = base.setdefault("method", {})
    method.update(variant.method())
    if not variant.vision_only:
        # where v, g come from in every IMU variant (training.velocity; L_vg only trains the 'nets' source)
        method.pop("gravity_source", None)
        method.update(VG_SOURCES[plan.opts.vg_source])
    base.setdefault("optim", {})["max_steps"] = int(plan.opts.steps)
    path = plan.root / "configs" / f"{variant.name}.yaml"
    header = f"# ablation variant {variant.name} (table {variant.table}, degrade {variant.degrade}) from {base_path}\n"
    write_text_atomic(path, header + yaml.safe_dump(base, sort_keys=False))
    return path


def _train(plan: _Plan, variant: Variant, run: Runner) -> Path:
    run_dir = plan.root / "runs" / variant.name
    model = run_dir / "model.pt"
    if model.is_file() and (run_dir / "run.json").is_file():
        return model
    config = _variant_config(plan, variant)
    argv = plan.dynadepth("train", "--config", str(config), "--bag", *map(str, plan.train_bags(variant.degrade)),
                          "--out", str(run_dir), "--max-steps", str(plan.opts.steps), "--device", plan.opts.device,
                          "--quiet")
    if plan.opts.val_bags:
        argv += ["--val-bag", *map(str, plan.opts.val_bags)]
    if (run_dir / "checkpoints" / "last.pt").is_file():
        argv.append("--resume")
    argv += list(plan.opts.extra_train_args)
    run(argv, plan.logs / f"train_{variant.name}.log")
    if not model.is_file():
        raise EvaluationError(f"training {variant.name} finished without {model}: see {plan.logs}")
    return model


def _evaluate(plan: _Plan, variant: Variant, model: Path, run: Runner) -> dict[str, Any]:
    result = plan.root / "results" / f"{variant.name}.json"
    if not result.is_file():
        argv = plan.dynadepth("eval", "--checkpoint", str(model), "--bag", str(plan.test_bag()), "--json", str(result),
                              "--degrade", variant.degrade, "--device", plan.opts.device, "--no-progress")
        if plan.opts.eval_frames:
            argv += ["--max-frames", str(plan.opts.eval_frames)]
        run(argv, plan.logs / f"eval_{variant.name}.log")
    try:
        data: dict[str, Any] = json.loads(result.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise EvaluationError(f"cannot read the evaluation result {result}: {err}; delete it to re-evaluate") from err
    return data


def run_ablation(opts: AblationOptions, run: Runner = subprocess_runner,
                 progress: Callable[[int, str], None] | None = None) -> dict[str, dict[str, Any]]:
    """Run (or resume) the selected variants; writes and returns ``{variant: eval JSON}``.

    ``progress(done, name)`` is called before each variant (``done`` variants finished so far).
    """
    if opts.steps < 1:
        raise EvaluationError(f"--steps must be >= 1, got {opts.steps}")
    if opts.vg_source not in VG_SOURCES:
        raise EvaluationError(f"--vg-source must be one of {', '.join(VG_SOURCES)}, got {opts.vg_source!r}")
    variants = select_variants(opts.tables, opts.variants)
    plan = _Plan(opts)
    plan.root.mkdir(parents=True, exist_ok=True)
    _ensure_data(plan, variants, run)
    results: dict[str, dict[str, Any]] = {}
    for done, variant in enumerate(variants):
        if progress is not None:
            progress(done, variant.name)
        results[variant.name] = _evaluate(plan, variant, _train(plan, variant, run), run)
        write_tables(plan.root, variants, results, opts)
    return results


def _cell(value: Any, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _tick(flag: bool) -> str:
    return "✓" if flag else ""


def write_tables(root: Path, variants: Sequence[Variant], results: dict[str, dict[str, Any]],
                 opts: AblationOptions) -> Path:
    """``ablation.md`` (Tables 3 and 4 in the paper's layout) and ``ablation.json``; returns the .md path."""
    metric_head = " | ".join(["AbsRel", "SqRel", "RMSE", "RMSE_log", "δ<1.25", "δ<1.25²", "δ<1.25³"])
    lines = [
        "# Ablations on synthetic data",
        "",
        f"Budget: {opts.steps} training steps per variant, base config `{opts.config}`; "
        "depth metrics median-scaled (as in the paper), Scale = mean ± std of median(gt)/median(pred), "
        "metric AbsRel without any scaling. Rows missing a result are still running or failed.",
        "",
    ]
    for table, title in (("3", "Table 3: IMU losses and EKF"), ("4", "Table 4: vision degradation")):
        rows = [v for v in variants if v.table == table]
        if not rows:
            continue
        lines += [f"## {title}", ""]
        head = f"| variant | type | EKF | L_photo^IMU | L_photo^cons | L_vg | Scale | {metric_head} | metric AbsRel |"
        lines.append(head)
        lines.append("|" + "---|" * 15)
        for v in rows:
            data = results.get(v.name)
            kind = {"none": "clean", "illumination": "IC", "moving-objects": "MO"}[v.degrade]
            flags = [_tick(v.use_ekf and not v.vision_only), _tick(v.imu_photo), _tick(v.consistency),
                     _tick(v.vg and not v.vision_only)]
            if data is None:
                cells = ["–"] * 9
            else:
                depth = data["depth"]
                ratio = depth["scale_ratio"]
                scale = "–" if ratio["mean"] is None else f"{ratio['mean']:.3f} ± {ratio['std']:.3f}"
                cells = [scale, *[_cell(depth["median_scaled"][k]) for k in DEPTH_KEYS],
                         _cell(depth["metric"]["abs_rel"])]
            lines.append(f"| {v.name} | {kind} | " + " | ".join(flags + cells) + " |")
        lines.append("")
    md = root / "ablation.md"
    write_text_atomic(md, "\n".join(lines))
    write_json_atomic(root / "ablation.json", {
        "steps": opts.steps, "config": str(opts.config),
        "variants": {v.name: {"table": v.table, "degrade": v.degrade, **v.method(),
                              "result": results.get(v.name)} for v in variants},
    })
    return md
