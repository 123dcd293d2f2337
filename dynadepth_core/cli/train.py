"""`dynadepth train`: train the DynaDepth networks from bags (docs/TRAINING.md).

    dynadepth train --config config/train_cpu.yaml --bag A.mcap B.mcap --out runs/x [--resume]
                    [--max-steps N] [--device auto|cpu|cuda] [--val-bag V]

The same command under ``torchrun --nproc_per_node N`` runs distributed data parallel.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from dynadepth_core.errors import DynaDepthError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of `dynadepth train`."""
    parser.add_argument(
        "--config", required=True, help="training config YAML (config/train_cpu.yaml, train_paper.yaml)"
    )
    parser.add_argument("--bag", nargs="+", required=True, metavar="BAG", help="training bag(s) (rosbag2 directories)")
    parser.add_argument(
        "--out", required=True, metavar="RUN_DIR", help="run directory (config, CSV, TensorBoard, checkpoints)"
    )
    parser.add_argument("--resume", action="store_true", help="continue the run in RUN_DIR from checkpoints/last.pt")
    parser.add_argument("--max-steps", type=int, default=None, help="override optim.max_steps (the step budget)")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"], help="where to train")
    parser.add_argument("--val-bag", nargs="*", default=[], metavar="BAG", help="bag(s) with GT depth for validation")
    parser.add_argument("--precision", choices=["fp32", "bf16", "fp16"], default=None, help="override run.precision")
    parser.add_argument(
        "--threads", type=int, default=None, help="override run.num_threads (torch threads per process)"
    )
    parser.add_argument(
        "--imagenet-weights",
        default=None,
        metavar="FILE",
        help="local torchvision ResNet state dict to initialise the encoders (width 1 only)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--init-from",
        default=None,
        metavar="CKPT",
        help="start a new run from CKPT's weights (fresh optimizer; the step count continues)",
    )


def run(args: argparse.Namespace) -> int:
    """Run `dynadepth train`."""
    from dynadepth_core.training.config import load_config
    from dynadepth_core.training.trainer import TrainRequest, train

    cfg = load_config(args.config)
    if args.precision:
        cfg.run.precision = args.precision
    if args.threads is not None:
        cfg.run.num_threads = args.threads
    if args.imagenet_weights:
        cfg.run.imagenet_weights = args.imagenet_weights
    if args.max_steps is not None and args.max_steps < 1:
        raise DynaDepthError(f"--max-steps must be >= 1, got {args.max_steps}")
    req = TrainRequest(
        bags=list(args.bag),
        out_dir=Path(args.out),
        val_bags=list(args.val_bag or []),
        resume=args.resume,
        max_steps=args.max_steps,
        device=args.device,
        command=shlex.join(["dynadepth", "train", *sys.argv[2:]]),
        quiet=args.quiet,
        init_from=Path(args.init_from) if args.init_from else None,
    )
    summary = train(cfg, req)
    if summary.get("world_size", 1) == 1 or summary.get("rank", 0) == 0:
        msg = f"trained {summary['step']} steps in {summary['wall_time_s']:.0f} s -> {req.out_dir / 'model.pt'}"
        if "val_abs_rel" in summary:
            msg += f" (val abs_rel {summary['val_abs_rel']:.4f}, scale {summary['val_scale_mean']:.3f})"
        print(msg)
    return 0
