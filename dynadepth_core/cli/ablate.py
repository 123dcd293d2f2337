"""``dynadepth ablate``: train and evaluate the paper's Table 3/4 variants on synthetic data.

    dynadepth ablate --out out/ablation --steps 3000            # all of Table 3 and 4 (hours on a CPU)
    dynadepth ablate --out out/abl_tiny --steps 2 --variants t3_full,t3_vision_only \\
        --synth-frames 12 --synth-test-frames 8 --synth-size 96 320 --eval-frames 8   # a smoke run

Resumable: run the same command again after an interruption and finished steps are skipped
(docs/EVALUATION.md). Tables go to ``OUT/ablation.md`` and ``OUT/ablation.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dynadepth_core.errors import DynaDepthError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of `dynadepth ablate`."""
    parser.add_argument("--out", required=True, type=Path, help="output folder (data, runs, results, tables)")
    parser.add_argument("--config", type=Path, default=Path("config/train_cpu.yaml"),
                        help="base training config; each variant overrides its method switches (default "
                             "config/train_cpu.yaml)")
    parser.add_argument("--steps", type=int, default=3000, help="training steps per variant (the fixed budget)")
    parser.add_argument("--tables", default="3,4", help="which tables: 3, 4 or 3,4 (default)")
    parser.add_argument("--variants", default="", help="comma-separated variant names instead of whole tables")
    parser.add_argument("--list", action="store_true", help="list the variants and exit")
    parser.add_argument("--train-bag", nargs="*", type=Path, default=[],
                        help="train on these bags instead of synthetic drives (Table 4 then degrades only at eval)")
    parser.add_argument("--test-bag", type=Path, default=None, help="held-out bag with ground truth")
    parser.add_argument("--val-bag", nargs="*", type=Path, default=[], help="validation bag(s) for the trainer")
    parser.add_argument("--synth-frames", type=int, default=300, help="frames per synthetic training drive")
    parser.add_argument("--synth-test-frames", type=int, default=100, help="frames of the synthetic test drive")
    parser.add_argument("--synth-train-seeds", type=int, nargs="+", default=[1, 2], help="training drive seeds")
    parser.add_argument("--synth-test-seed", type=int, default=100, help="test drive seed (unseen world)")
    parser.add_argument("--synth-size", type=int, nargs=2, metavar=("H", "W"), default=None,
                        help="synthetic image size (default: synth's 192x640)")
    parser.add_argument("--eval-frames", type=int, default=None, help="evaluate only the first N test frames")
    parser.add_argument("--vg-source", default="vehicle", choices=["vehicle", "nets", "imu", "oracle"],
                        help="where IMU variants take v and g from in training: vehicle (GNSS speed along "
                        "base_link x, the default), nets (the paper: M_v/M_g + L_vg), imu (alignment), oracle (GT)")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"], help="training/eval device")
    parser.add_argument("--train-arg", action="append", default=[],
                        help="extra argument passed to `dynadepth train` (repeatable), e.g. --train-arg=--threads=2")


def run(args: argparse.Namespace) -> int:
    """Run `dynadepth ablate`."""
    from dynadepth_core.evaluation.ablation import AblationOptions, run_ablation, select_variants

    tables = tuple(t.strip() for t in args.tables.split(",") if t.strip())
    names = tuple(n.strip() for n in args.variants.split(",") if n.strip())
    variants = select_variants(tables, names)
    if args.list:
        for v in variants:
            print(f"{v.name:<24} table {v.table}  ekf={int(v.use_ekf)} imu_photo={int(v.imu_photo)} "
                  f"cons={int(v.consistency)} vg={int(v.vg)} degrade={v.degrade}")
        return 0
    if args.steps < 1:
        raise DynaDepthError(f"--steps must be >= 1, got {args.steps}")
    opts = AblationOptions(
        out_dir=args.out, config=args.config, steps=args.steps, tables=tables, variants=names,
        train_bags=tuple(args.train_bag), test_bag=args.test_bag, val_bags=tuple(args.val_bag),
        synth_frames=args.synth_frames, synth_test_frames=args.synth_test_frames,
        synth_train_seeds=tuple(args.synth_train_seeds), synth_test_seed=args.synth_test_seed,
        synth_size=tuple(args.synth_size) if args.synth_size else None, eval_frames=args.eval_frames,
        device=args.device, vg_source=args.vg_source, extra_train_args=tuple(args.train_arg),
    )
    from dynadepth_core.progress import progress_bar

    bar = progress_bar(total=len(variants), desc="ablate", unit="variant", dynamic_ncols=True)

    def step(done: int, name: str) -> None:
        bar.n = done
        bar.set_postfix_str(name)  # refreshes the bar

    try:
        run_ablation(opts, progress=step)
        bar.n = len(variants)
        bar.refresh()
    finally:
        bar.close()
    print(f"tables: {args.out / 'ablation.md'}", file=sys.stderr)
    print((args.out / "ablation.md").read_text())
    return 0
