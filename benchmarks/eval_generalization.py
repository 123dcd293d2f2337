"""The "old vs new" generalization table of issue #14 in one command, for two (or more) checkpoints.

    python -m benchmarks.eval_generalization --checkpoints /work/notes/model_2026-12-13.pt \\
        dynadepth_core/models/dynadepth_default.pt --names 2026-12-13 new --out-dir out/generalization

For every checkpoint, with `dynadepth eval` (the node's estimator, docs/EVALUATION.md):

* the default world's unseen seeds (``--default-seeds``, 100 frames at 640x192 each; targets: metric
  AbsRel <= 0.10, scale 1.00 +- 0.03);
* the held-out style family's seeds (``--heldout-seeds``, ``dynadepth synth --world heldout``, 40 frames;
  targets: metric AbsRel <= 0.15, scale 1.00 +- 0.08);
* the real KITTI frame of ``shared/data/real`` (benchmark ground-truth PNG, Garg crop, 80 m; targets:
  median-scaled AbsRel <= 0.25, metric scale ratio 0.85-1.15), and the projected raw scan beside it.

Bags are rendered once into ``OUT/bags`` and every eval JSON is kept in ``OUT/json``: a second run
only evaluates what is missing (``--force`` re-evaluates). The tables go to ``OUT/generalization.md``
(and ``.json``) and are printed; every command run is listed in the markdown.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "real"
DYNADEPTH = [sys.executable, "-m", "dynadepth_core.cli.main"]

TARGETS = {
    "default": {"metric_abs_rel": "≤ 0.10", "scale": "1.00 ± 0.03"},
    "heldout": {"metric_abs_rel": "≤ 0.15", "scale": "1.00 ± 0.08"},
    "kitti": {"median_scaled_abs_rel": "≤ 0.25 (stretch ≤ 0.15)", "scale": "0.85–1.15"},
}


@dataclass(frozen=True)
class TestSet:
    """One evaluation input: a synthetic bag (world, seed) or the real KITTI frame (world 'kitti')."""

    world: str
    seed: int | None = None

    @property
    def key(self) -> str:
        return self.world if self.seed is None else f"{self.world}_s{self.seed}"


def synth_command(test: TestSet, bag: Path, frames: int) -> list[str]:
    """`dynadepth synth` of a synthetic test set (640x192, one worker: deterministic per seed)."""
    return [*DYNADEPTH, "synth", "--world", test.world, "--seed", str(test.seed), "--frames", str(frames),
            "--width", "640", "--height", "192", "--out", str(bag), "--workers", "1"]


def eval_command(test: TestSet, checkpoint: str, bag: Path | None, out_json: Path, real: Path,
                 extra: list[str]) -> list[str]:
    """`dynadepth eval` of one checkpoint on one test set, writing ``out_json``."""
    if test.world == "kitti":
        kitti = real / "kitti_frame_fullres"
        source = ["--image", str(kitti / "sync_rect" / "cam_02.png"),
                  "--gt-png", str(kitti / "depth_completion" / "groundtruth_image_02.png"),
                  "--velodyne", str(kitti / "lidar_data.bin"), "--calib", str(kitti)]
    else:
        source = ["--bag", str(bag), "--no-progress"]
    return [*DYNADEPTH, "eval", *source, "--checkpoint", checkpoint, "--json", str(out_json), "--overwrite", *extra]


def _run(cmd: list[str], log: list[str], dry_run: bool) -> None:
    text = shlex.join(["dynadepth", *cmd[len(DYNADEPTH):]]) if cmd[: len(DYNADEPTH)] == DYNADEPTH else shlex.join(cmd)
    log.append(text)
    print(f"$ {text}", file=sys.stderr, flush=True)
    if dry_run:
        return
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise SystemExit(f"eval_generalization: failed ({proc.returncode}): {text}\n" + "\n".join(tail))


def _numbers(summary: dict[str, Any]) -> dict[str, float]:
    depth = summary["depth"]
    return {"median_scaled_abs_rel": depth["median_scaled"]["abs_rel"], "metric_abs_rel": depth["metric"]["abs_rel"],
            "metric_rmse": depth["metric"]["rmse"], "metric_a1": depth["metric"]["a1"],
            "scale_mean": depth["scale_ratio"]["mean"], "scale_std": depth["scale_ratio"]["std"]}


def _mean(rows: list[dict[str, float]], key: str) -> float:
    return sum(r[key] for r in rows) / len(rows)


def build_tables(results: dict[str, dict[str, dict[str, Any]]], names: list[str]) -> str:
    """Markdown: the summary against the issue's targets, then one row per model x test set.

    results: name -> test key (``default_s100``, ``heldout_s101``, ``kitti``) -> eval JSON summary.
    """
    worlds = [("default", "default world, unseen seeds"), ("heldout", "held-out style family"),
              ("kitti", "real KITTI frame (GT PNG, Garg crop, 80 m)")]
    head = "| test data | figure | target | " + " | ".join(names) + " |"
    lines = [head, "|" + "---|" * (3 + len(names))]
    for world, label in worlds:
        per_model = {n: [_numbers(s) for k, s in sorted(results.get(n, {}).items())
                         if k == world or k.startswith(world + "_s")] for n in names}
        if not any(per_model.values()):
            continue
        seeds = sorted({k for n in names for k in results.get(n, {}) if k == world or k.startswith(world + "_s")})
        where = f"{label} ({', '.join(s.split('_s')[-1] for s in seeds)})" if world != "kitti" else label
        figures = (("median-scaled AbsRel", "median_scaled_abs_rel"), ("metric scale ratio", "scale")) \
            if world == "kitti" else (("metric AbsRel", "metric_abs_rel"), ("scale mean ± std (seed avg.)", "scale"),
                                      ("median-scaled AbsRel", "median_scaled_abs_rel"))
        for i, (title, key) in enumerate(figures):
            cells = []
            for n in names:
                rows = per_model[n]
                if not rows:
                    cells.append("–")
                elif key == "scale":
                    cells.append(f"{_mean(rows, 'scale_mean'):.3f}" + ("" if world == "kitti" else
                                                                       f" ± {_mean(rows, 'scale_std'):.3f}"))
                else:
                    each = " / ".join(f"{r[key]:.3f}" for r in rows)
                    cells.append(each if len(rows) == 1 else f"{_mean(rows, key):.3f} ({each})")
            target = TARGETS[world].get(key, "")
            lines.append(f"| {where if i == 0 else ''} | {title} | {target} | " + " | ".join(cells) + " |")
    lines += ["", "| model | test set | median-scaled AbsRel | metric AbsRel | RMSE [m] | δ<1.25 | scale |",
              "|---|---|---|---|---|---|---|"]
    for n in names:
        for key, summary in sorted(results.get(n, {}).items()):
            r = _numbers(summary)
            lines.append(f"| {n} | {key} | {r['median_scaled_abs_rel']:.3f} | {r['metric_abs_rel']:.3f} | "
                         f"{r['metric_rmse']:.3f} | {r['metric_a1']:.3f} | "
                         f"{r['scale_mean']:.3f} ± {r['scale_std']:.3f} |")
            scan = summary.get("depth_by_gt", {}).get("velodyne")
            if scan is not None:
                r = _numbers({"depth": scan})
                lines.append(f"| {n} | {key} (raw Velodyne scan) | {r['median_scaled_abs_rel']:.3f} | "
                             f"{r['metric_abs_rel']:.3f} | {r['metric_rmse']:.3f} | {r['metric_a1']:.3f} | "
                             f"{r['scale_mean']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.eval_generalization", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoints", nargs="+", required=True, help="checkpoints to compare (old first)")
    parser.add_argument("--names", nargs="+", default=None, help="column names (default: the file stems)")
    parser.add_argument("--out-dir", default="out/generalization", help="bags/, json/ and the tables go here")
    parser.add_argument("--default-seeds", type=int, nargs="*", default=[100, 101, 102])
    parser.add_argument("--heldout-seeds", type=int, nargs="*", default=[100, 101, 102])
    parser.add_argument("--default-frames", type=int, default=100, help="frames per default-world drive")
    parser.add_argument("--heldout-frames", type=int, default=40, help="frames per held-out drive")
    parser.add_argument("--real-data", default=str(REAL), help=f"shared real-data folder (default {REAL})")
    parser.add_argument("--no-kitti", action="store_true", help="leave out the real KITTI frame")
    parser.add_argument("--eval-args", default="", help="extra `dynadepth eval` options, e.g. '--device cpu'")
    parser.add_argument("--force", action="store_true", help="re-run evaluations whose JSON exists")
    parser.add_argument("--dry-run", action="store_true", help="print the commands only")
    args = parser.parse_args(argv)
    names = args.names or [Path(c).stem for c in args.checkpoints]
    if len(names) != len(args.checkpoints) or len(set(names)) != len(names):
        parser.error("--names: one distinct name per checkpoint")
    out = Path(args.out_dir)
    real = Path(args.real_data)
    tests = [TestSet("default", s) for s in args.default_seeds] + [TestSet("heldout", s) for s in args.heldout_seeds]
    if not args.no_kitti:
        if (real / "kitti_frame_fullres").is_dir():
            tests.append(TestSet("kitti"))
        else:
            print(f"eval_generalization: no {real / 'kitti_frame_fullres'}: the real KITTI row is left out",
                  file=sys.stderr)
    log: list[str] = []
    results: dict[str, dict[str, dict[str, Any]]] = {n: {} for n in names}
    extra = shlex.split(args.eval_args)
    for test in tests:
        bag = None
        if test.world != "kitti":
            bag = out / "bags" / test.key
            frames = args.default_frames if test.world == "default" else args.heldout_frames
            if not (bag / "metadata.yaml").is_file():
                _run(synth_command(test, bag, frames), log, args.dry_run)
        for name, ckpt in zip(names, args.checkpoints):
            js = out / "json" / f"{name}_{test.key}.json"
            if args.force or not js.is_file():
                js.parent.mkdir(parents=True, exist_ok=True)
                _run(eval_command(test, ckpt, bag, js, real, extra), log, args.dry_run)
            if js.is_file():
                results[name][test.key] = json.loads(js.read_text())
    if args.dry_run:
        return 0
    from dynadepth_core.files import write_json_atomic, write_text_atomic

    table = build_tables(results, names)
    checkpoints = "\n".join(f"- {n}: `{c}`" for n, c in zip(names, args.checkpoints))
    commands = "\n".join(log) if log else "(all results were already in json/)"
    invoked = shlex.join(sys.argv[1:] if argv is None else argv)
    md = (f"# Generalization: {' vs '.join(names)}\n\n{checkpoints}\n\n{table}\n"
          f"Command: `python -m benchmarks.eval_generalization {invoked}`\n\n"
          f"Commands run:\n```bash\n{commands}\n```\n")
    write_text_atomic(out / "generalization.md", md)
    write_json_atomic(out / "generalization.json", {"checkpoints": dict(zip(names, args.checkpoints)),
                                                    "results": {n: {k: _numbers(s) for k, s in r.items()}
                                                                for n, r in results.items()}})
    print(table)
    print(f"wrote {out / 'generalization.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
