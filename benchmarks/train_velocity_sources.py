"""Issue #18's side-by-side table: where the scale comes from, on the same data, budget and test drives.

    python -m benchmarks.train_velocity_sources --data-dir runs/ship/data --out out/sources --steps 400

Trains one model per velocity source with the shipped recipe's data (``--recipe``, rendered into
``--data-dir`` if missing), the same base config, schedule, seed and step budget, two runs at a time
(one torch thread each, the 2-core CPU layout of ``make model``), then evaluates every model with
``benchmarks.eval_generalization`` (``dynadepth eval``: the node's estimator) on the default world's
unseen seeds and writes ``OUT/sources.md`` / ``.json``: depth (metric and median-scaled AbsRel, scale
ratio), ego-motion (camera + IMU fused, the visual measurement (tracks), the pose net alone: RPE; fused NEES)
and the training EKF's mean translation gain over the last 10 % of the run per source.

The rows (``--variants``):

* ``oracle``            -- ground-truth v, g: the upper bound, never shipped;
* ``gnss``              -- the shipped default: GNSS speed along the vehicle's forward axis;
* ``imu``               -- no speed sensor: visual-inertial alignment (its ``align_*`` keys as in
  ``config/train_cpu_imu.yaml``; weak on car motion by design, reported as it is);
* ``constant_velocity`` -- ``gnss`` with the accelerometer's motion part removed
  (``method.imu_accel: false``): what the accelerometer itself contributes;
* ``vision_only``       -- every IMU term off (monodepth2-style): up-to-scale depth.

Every IMU row except ``imu`` starts its translation head at the mean GNSS step
(``method.pose_trans_init: gnss``, a sensor); ``imu`` and ``vision_only`` have no speed sensor and
start at zero. Resumable: finished runs are not retrained (interrupted ones ``--resume``), existing
eval JSONs are not recomputed.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from dynadepth_core.files import write_json_atomic, write_text_atomic
from dynadepth_core.training.logger import read_metrics
from dynadepth_core.training.recipe import load_recipe, render, run_finished, run_trainings, train_command
from dynadepth_core.training.ship import gain_summary

REPO = Path(__file__).resolve().parents[1]

IMU_KEYS = ("align_window", "align_stride", "align_start", "align_refresh_every", "align_min_condition",
            "align_gyro_fallback")
VARIANTS: dict[str, dict[str, Any]] = {
    "oracle": {"velocity_source": "oracle", "pose_trans_init": "gnss"},
    "gnss": {"velocity_source": "gnss", "gnss_velocity": "vehicle", "pose_trans_init": "gnss"},
    "imu": {"velocity_source": "imu", "pose_trans_init": "none"},
    "constant_velocity": {"velocity_source": "gnss", "gnss_velocity": "vehicle", "pose_trans_init": "gnss",
                          "imu_accel": False},
    "vision_only": {"use_ekf": False, "imu_photo": False, "consistency": False, "vg": False,
                    "pose_trans_init": "none"},
}
"""Row name -> the ``method:`` keys over the base config."""


def variant_config(base_path: Path, imu_path: Path, name: str, steps: int, out: Path) -> Path:
    """Write ``OUT/configs/NAME.yaml``: the base config with the row's method keys and the budget."""
    cfg = yaml.safe_load(base_path.read_text()) or {}
    method = cfg.setdefault("method", {})
    method.update(VARIANTS[name])
    if name == "imu":
        imu = (yaml.safe_load(imu_path.read_text()) or {}).get("method", {})
        method.update({k: imu[k] for k in IMU_KEYS if k in imu})
    if name == "vision_only":
        cfg.setdefault("data", {})["flip_prob"] = 0.5  # as the shipped baseline (no mirrored motion needed)
    cfg.setdefault("optim", {})["max_steps"] = steps
    path = out / "configs" / f"{name}.yaml"
    header = f"# velocity-source row '{name}' of benchmarks.train_velocity_sources, from {base_path}\n"
    write_text_atomic(path, header + yaml.safe_dump(cfg, sort_keys=False))
    return path


def train_rows(names: list[str], bags: dict[str, list[Path]], args: argparse.Namespace) -> dict[str, Path]:
    """Train every row (``--parallel`` at a time); returns name -> run directory."""
    runs = {n: args.out / "runs" / n for n in names}
    todo = [n for n in names if not run_finished(runs[n], args.steps)]
    for i in range(0, len(todo), args.parallel):
        group = todo[i : i + args.parallel]
        threads = max(1, 2 // len(group)) if args.threads == 0 else args.threads
        run_trainings({name: (train_command(variant_config(args.base_config, args.imu_config, name, args.steps,
                                                           args.out), bags, runs[name], args.steps, threads),
                              runs[name]) for name in group})
    return runs


def _late_gain(metrics: Path) -> float | None:
    """The run's ``ekf_gain_mean`` as a shipped model card records it (:func:`training.ship.gain_summary`:
    the mean translation gain over the last 10 % of the logged rows); None without a log or a gain."""
    return gain_summary(read_metrics(metrics))["ekf_gain_mean"] if metrics.is_file() else None


def _mean(xs: list[float]) -> float:
    return sum(xs) / len(xs) if xs else float("nan")


def table(names: list[str], runs: dict[str, Path], eval_dir: Path, seeds: list[int], steps: int) -> dict[str, Any]:
    """Per row: the seed-averaged figures of the eval JSONs (None where a JSON is missing)."""
    rows: dict[str, Any] = {}
    for name in names:
        per = []
        for seed in seeds:
            f = eval_dir / "json" / f"src_{name}_default_s{seed}.json"
            if f.is_file():
                per.append(json.loads(f.read_text()))
        if not per:
            rows[name] = None
            continue
        ego = [d.get("ego_motion") or {} for d in per]
        rows[name] = {
            "seeds": seeds[: len(per)],
            "metric_abs_rel": [d["depth"]["metric"]["abs_rel"] for d in per],
            "median_scaled_abs_rel": [d["depth"]["median_scaled"]["abs_rel"] for d in per],
            "scale_mean": [d["depth"]["scale_ratio"]["mean"] for d in per],
            "scale_std": [d["depth"]["scale_ratio"]["std"] for d in per],
            "fused_rpe_m": [e.get("fused", {}).get("rpe_trans_m") for e in ego],
            "vision_rpe_m": [e.get("vision", {}).get("rpe_trans_m") for e in ego],
            "pose_net_rpe_m": [e.get("pose_net", {}).get("rpe_trans_m") for e in ego],
            "ekf_gain_trans": _late_gain(runs[name] / "metrics.csv"),
            "fused_nees": [e.get("fused", {}).get("nees") for e in ego],
            "step_m": [e.get("fused", {}).get("gt_step_m") for e in ego],
            "run": str(runs[name]),
        }
    return {"steps": steps, "rows": rows}


def _fmt(xs: list[Any], digits: int = 3) -> str:
    vals = [x for x in xs if x is not None]
    if not vals:
        return "–"
    per = " / ".join(f"{x:.{digits}f}" for x in vals)
    return f"{_mean(vals):.{digits}f} ({per})" if len(vals) > 1 else f"{vals[0]:.{digits}f}"


def write_markdown(result: dict[str, Any], path: Path, command: str) -> str:
    lines = [
        f"# Where the scale comes from: {result['steps']} training steps per row, same data and schedule",
        "",
        "| source | metric AbsRel | scale mean (± std over frames, seed avg.) | median-scaled AbsRel | "
        "fused RPE [m] | visual (tracks) RPE [m] | pose-net RPE [m] | fused NEES | training EKF gain |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in result["rows"].items():
        if row is None:
            lines.append(f"| {name} | – | – | – | – | – | – | – | – |")
            continue
        scale = f"{_mean(row['scale_mean']):.3f} ± {_mean(row['scale_std']):.3f}"
        lines.append(f"| {name} | {_fmt(row['metric_abs_rel'])} | {scale} | {_fmt(row['median_scaled_abs_rel'])} | "
                     f"{_fmt(row['fused_rpe_m'])} | {_fmt(row['vision_rpe_m'])} | "
                     f"{_fmt(row.get('pose_net_rpe_m', []))} | {_fmt(row['fused_nees'], 1)} | "
                     f"{_fmt([row.get('ekf_gain_trans')], 4)} |")
    lines += ["", f"Command: `{command}`", ""]
    text = "\n".join(lines)
    write_text_atomic(path, text)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipe", type=Path, default=REPO / "config" / "ship.yaml", help="data of this recipe")
    parser.add_argument("--data-dir", type=Path, default=REPO / "runs" / "ship" / "data",
                        help="the recipe's rendered drives (rendered here if missing)")
    parser.add_argument("--out", type=Path, default=REPO / "out" / "sources", help="configs/, runs/, tables")
    parser.add_argument("--eval-dir", type=Path, default=None,
                        help="eval_generalization's bags/ and json/ (default OUT/eval; reuse one to share bags)")
    parser.add_argument("--steps", type=int, default=400, help="training steps per row (the budget)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--base-config", type=Path, default=REPO / "config" / "train_cpu.yaml")
    parser.add_argument("--imu-config", type=Path, default=REPO / "config" / "train_cpu_imu.yaml",
                        help="where the imu row's align_* keys come from")
    parser.add_argument("--parallel", type=int, default=2, help="runs at once")
    parser.add_argument("--threads", type=int, default=0, help="torch threads per run (0: 2 cores / runs at once)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102], help="default-world test seeds")
    parser.add_argument("--no-eval", action="store_true", help="train only")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.parallel < 1:
        parser.error("--steps and --parallel must be >= 1")
    recipe = load_recipe(args.recipe)
    bags = render(recipe, args.data_dir)
    runs = train_rows(args.variants, bags, args)
    eval_dir = args.eval_dir or args.out / "eval"
    if not args.no_eval:
        cmd = [sys.executable, "-m", "benchmarks.eval_generalization", "--checkpoints",
               *[str(runs[n] / "model.pt") for n in args.variants], "--names", *[f"src_{n}" for n in args.variants],
               "--default-seeds", *map(str, args.seeds), "--heldout-seeds", "--no-kitti", "--out-dir", str(eval_dir)]
        print("+", shlex.join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=REPO)
    result = table(args.variants, runs, eval_dir, args.seeds, args.steps)
    command = "python -m benchmarks.train_velocity_sources " + shlex.join(argv if argv is not None else sys.argv[1:])
    write_json_atomic(args.out / "sources.json", {**result, "command": command})
    print(write_markdown(result, args.out / "sources.md", command))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
