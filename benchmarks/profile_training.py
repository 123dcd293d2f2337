"""Profile of one training step by stage (torch.profiler), the breakdown in docs/PERFORMANCE.md.

Usage: ``.venv/bin/python -m benchmarks.profile_training --bag BAG [--steps 4] [--precision bf16]
[--no-channels-last] [--no-compile] [--top 25]``

Builds the trainer with ``config/train_cpu.yaml``'s settings (v/g from the bag's odometry, no
validation), runs 2 warm-up steps, then profiles ``--steps`` steps. The stages (nets forward, EKF
fusion, warps, photometric terms, consistency, smoothness, Adam, data) are wrapped in
``record_function`` here, in this process only; convolution backward and the other operators are
read from the operator table. Prints ms per step.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml
from torch.profiler import ProfilerActivity, profile, record_function

from benchmarks.bench_training import ROOT
from dynadepth_core.data.sample import Sample


def _labelled(fn: Any, label: str) -> Any:
    """``fn`` inside a profiler ``record_function(label)``."""

    @functools.wraps(fn)
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        with record_function(label):
            return fn(*args, **kwargs)

    return wrapped


def _wrap(owner: Any, name: str, label: str) -> None:
    setattr(owner, name, _labelled(getattr(owner, name), label))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", required=True)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--precision", default="bf16", choices=["fp32", "bf16"])
    parser.add_argument("--no-channels-last", action="store_true")
    parser.add_argument("--no-compile", action="store_true")
    parser.add_argument("--top", type=int, default=25, help="operators by self time")
    args = parser.parse_args(argv)

    import dynadepth_core.training.step as step
    from dynadepth_core.training.config import config_from_dict
    from dynadepth_core.training.trainer import Trainer, TrainRequest

    d = yaml.safe_load((ROOT / "config" / "train_cpu.yaml").read_text())
    d["method"] = {k: v for k, v in d["method"].items() if k in ("use_ekf", "imu_photo", "consistency", "vg")}
    d["method"]["velocity_source"] = "oracle"  # any source costs the same; this one needs no GNSS topic
    d["run"].update(val_every=0, precision=args.precision, channels_last=not args.no_channels_last,
                    compile_losses=not args.no_compile)
    cfg = config_from_dict(d)
    for name, label in (("imu_motions", "ekf (imu_motions)"),
                        ("photometric_term", "photometric terms"), ("consistency_term", "consistency"),
                        ("edge_aware_smoothness", "smoothness")):
        _wrap(step, name, label)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, TrainRequest(bags=[args.bag], out_dir=Path(tmp) / "run", device="cpu", quiet=True))
        _wrap(trainer.forward, "forward", "nets forward")
        # the step calls the warp through its options (compiled with compile_losses)
        trainer.opts = dataclasses.replace(trainer.opts, warp_fn=_labelled(trainer.opts.warp_fn, "warps"))
        _wrap(trainer.optimizer, "step", "adam")
        it = trainer.batches.iterate(0)

        def batch() -> Sample:
            with record_function("data"):
                return next(it)[1]

        for _ in range(2):
            trainer.train_step(batch())
            trainer.step += 1
        t = time.perf_counter()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(args.steps):
                with record_function("step"):
                    trainer.train_step(batch())
                trainer.step += 1
        wall = time.perf_counter() - t
    n = args.steps
    print(f"{n} steps, {wall / n:.2f} s/step under the profiler, precision run {trainer.precision}, "
          f"load {os.getloadavg()[0]:.1f}")
    events = prof.key_averages()
    stages = {"step", "data", "nets forward", "ekf (imu_motions)", "warps", "photometric terms", "consistency",
              "smoothness", "adam"}
    print(f"{'stage':<24}{'ms/step':>10}")
    for e in sorted((e for e in events if e.key in stages), key=lambda e: -e.cpu_time_total):
        print(f"{e.key:<24}{e.cpu_time_total / 1e3 / n:>10.1f}")
    print(f"{'operator (self time)':<56}{'ms/step':>10}{'calls':>7}")
    ops = sorted((e for e in events if e.key not in stages), key=lambda e: -e.self_cpu_time_total)
    for e in ops[: args.top]:
        print(f"{e.key[:55]:<56}{e.self_cpu_time_total / 1e3 / n:>10.1f}{e.count // n:>7}")


if __name__ == "__main__":
    main()
