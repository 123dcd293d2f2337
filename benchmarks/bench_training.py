"""Benchmark: training samples/s, fp32 vs bf16 autocast (and channels_last), in the same run.

Usage: ``.venv/bin/python -m benchmarks.bench_training [--preset cpu] [--batch 6] [--steps 5]
[--threads 1] [--variants fp32 bf16 bf16_cl] [--method dynadepth|vision] [--out out/bench/training.json]``

Each variant runs the full training step of ``dynadepth train`` (``Trainer.train_step``: nets,
EKF fusion, warps, losses, backward, Adam) on a fixed in-memory batch of the preset's resolution
(random images, a 10 m/s straight drive with 100 Hz IMU samples), after one warm-up step. The
reference is fp32 without channels_last: ``ratio = samples/s / fp32 samples/s``. Prints a table and
writes JSON atomically. Timings on a shared machine vary; compare ratios within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset

from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.trainer import Trainer, TrainRequest

VARIANTS = {"fp32": ("fp32", False), "bf16": ("bf16", False), "bf16_cl": ("bf16", True), "fp32_cl": ("fp32", True)}


class StraightDrive(Dataset):
    """``n`` identical samples of a camera moving 1 m forward per 0.1 s frame interval (IMU at rest in b)."""

    def __init__(self, n: int, height: int, width: int, imu_samples: int = 11) -> None:
        g = torch.Generator().manual_seed(0)
        self.n = n
        self.sample: dict[str, torch.Tensor] = {
            "images": torch.rand(3, 3, height, width, generator=g),
            "K": torch.tensor(
                [[0.58 * width, 0.0, width / 2 - 0.5], [0.0, 1.92 * height, height / 2 - 0.5], [0.0, 0.0, 1.0]]
            ),
            "T_cb": torch.tensor(
                [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
            ),
            "gt_v_ck": torch.tensor([0.0, 0.0, 10.0]),
            "gt_g_ck": torch.tensor([0.0, -9.80665, 0.0]),
            "speed": torch.full((3,), 10.0),
        }
        stamps = torch.arange(imu_samples, dtype=torch.int64) * (100_000_000 // (imu_samples - 1))
        accel = torch.zeros(imu_samples, 3)
        accel[:, 2] = 9.80665  # specific force of a level, unaccelerated IMU (z up)
        for w in ("prev", "next"):
            self.sample.update(
                {
                    f"imu_{w}_stamps_ns": stamps,
                    f"imu_{w}_gyro": torch.zeros(imu_samples, 3),
                    f"imu_{w}_accel": accel,
                    f"imu_{w}_mask": torch.ones(imu_samples, dtype=torch.bool),
                    f"pre_{w}_delta_R": torch.eye(3),
                    f"pre_{w}_alpha": torch.zeros(3),
                    f"pre_{w}_beta": torch.zeros(3),
                    f"pre_{w}_dt": torch.tensor(0.1),
                }
            )

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return dict(self.sample)


def bench_variant(name: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    precision, channels_last = VARIANTS[name]
    method = (
        {} if args.method == "dynadepth" else {"use_ekf": False, "imu_photo": False, "consistency": False, "vg": False}
    )
    cfg = config_from_dict(
        {
            "model": {"preset": args.preset},
            "method": {"velocity_source": "gt_odom", "gravity_source": "gt_odom", **method},
            "optim": {"batch_size": args.batch, "max_steps": 1000},
            "run": {"precision": precision, "channels_last": channels_last, "num_threads": args.threads},
        }
    )
    data = StraightDrive(args.batch * (args.steps + 1), cfg.model.height, cfg.model.width)
    trainer = Trainer(cfg, TrainRequest(bags=[], out_dir=tmp / name, device="cpu", quiet=True), datasets=(data, None))
    it = trainer.batches.iterate(0)
    trainer.train_step(next(it)[1])  # warm-up (allocations, oneDNN kernel selection)
    t = time.perf_counter()
    losses = []
    for _ in range(args.steps):
        trainer.step += 1
        _, logs = trainer.train_step(next(it)[1])
        losses.append(logs.get("loss", float("nan")))
    dt = time.perf_counter() - t
    return {
        "variant": name,
        "precision": precision,
        "channels_last": channels_last,
        "sec_per_step": dt / args.steps,
        "samples_per_s": args.steps * args.batch / dt,
        "last_loss": losses[-1],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    parser.add_argument("--batch", type=int, default=6)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--method", default="dynadepth", choices=["dynadepth", "vision"])
    parser.add_argument("--variants", nargs="+", default=["fp32", "bf16", "bf16_cl"], choices=list(VARIANTS))
    parser.add_argument("--out", type=Path, default=Path("out/bench/training.json"))
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.variants:
            rows.append(bench_variant(name, args, Path(tmp)))
    ref = next((r["samples_per_s"] for r in rows if r["variant"] == "fp32"), rows[0]["samples_per_s"])
    print(
        f"training step, preset {args.preset}, method {args.method}, batch {args.batch}, "
        f"{args.threads} thread(s), {args.steps} timed steps"
    )
    print(f"{'variant':<10} {'s/step':>8} {'samples/s':>10} {'ratio':>7}")
    for r in rows:
        r["ratio_vs_fp32"] = r["samples_per_s"] / ref
        print(f"{r['variant']:<10} {r['sec_per_step']:>8.3f} {r['samples_per_s']:>10.2f} {r['ratio_vs_fp32']:>7.2f}")
    result = {
        "benchmark": "training",
        "preset": args.preset,
        "method": args.method,
        "batch": args.batch,
        "threads": args.threads,
        "steps": args.steps,
        "rows": rows,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": str(torch.__version__),
        "load_average_1min": os.getloadavg()[0],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_name(args.out.name + ".tmp")
    tmp_out.write_text(json.dumps(result, indent=2))
    tmp_out.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
