"""Benchmark: batched preintegration vs a Python loop over GTSAM (the EKF step: ``bench_ekf``).

Usage: ``.venv/bin/python -m benchmarks.bench_preintegration [--intervals 10000] [--samples 11]
[--device cpu|cuda] [--repeats 3] [--gtsam-intervals N] [--out out/bench/preintegration.json]``

Prints a table and writes JSON (atomically) with the timings and the ratio GTSAM / ours.
Ours: one ``preintegrate_interval`` call on a (B, N) batch (deltas, 9x9 covariance, bias
Jacobians), float64. GTSAM: ``PreintegratedImuMeasurements`` with ``integrateMeasurement`` per
sample in a Python loop over the intervals (also computes its covariance and Jacobians).
"""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import call_times, gtsam_preintegration_loop
from dynadepth_core.files import write_json_atomic
from dynadepth_core.imu import ImuInterval, ImuNoise, preintegrate_interval

NOISE = ImuNoise()


def make_batch(intervals: int, samples: int, rate_hz: float = 100.0, seed: int = 0) -> ImuInterval:
    """Random IMU intervals (B, N) at ``rate_hz``: gyro ~ 0.3 rad/s, accel ~ g + 1 m/s^2, float64."""
    rng = np.random.default_rng(seed)
    step = round(1e9 / rate_hz)
    stamps = torch.arange(samples, dtype=torch.int64)[None].expand(intervals, samples) * step
    gyro = torch.as_tensor(rng.normal(0.0, 0.3, (intervals, samples, 3)))
    accel = torch.as_tensor(rng.normal(0.0, 1.0, (intervals, samples, 3)) + np.array([0.0, 0.0, 9.81]))
    mask = torch.ones(intervals, samples, dtype=torch.bool)
    return ImuInterval(stamps.contiguous(), gyro, accel, mask)


def _best_of(fn: Callable[[], object], repeats: int, device: str) -> float:
    return min(call_times(fn, repeats, device))


def bench_preintegration(args: argparse.Namespace) -> dict[str, Any]:
    """Ours (batched) vs GTSAM (loop) on the same samples; GTSAM timed on a subset and scaled."""
    batch = make_batch(args.intervals, args.samples)
    dev_batch = batch.to(args.device)
    bg = torch.full((3,), 1e-3, dtype=torch.float64, device=args.device)
    results: dict[str, Any] = {"intervals": args.intervals, "samples": args.samples, "device": args.device}
    for scheme in ("euler", "midpoint"):
        preintegrate_interval(dev_batch, bg, bg, NOISE, scheme)  # warm-up

        def ours(scheme: str = scheme) -> None:
            preintegrate_interval(dev_batch, bg, bg, NOISE, scheme)

        results[f"ours_{scheme}_s"] = _best_of(ours, args.repeats, args.device)
    batch32 = batch.to(args.device, torch.float32)

    def ours32() -> None:
        preintegrate_interval(batch32, bg.float(), bg.float(), NOISE, "midpoint")

    ours32()
    results["ours_midpoint_float32_s"] = _best_of(ours32, args.repeats, args.device)
    n_gtsam = min(args.gtsam_intervals or args.intervals, args.intervals)
    loop = gtsam_preintegration_loop(batch, args.samples, NOISE, n_gtsam)
    if loop is None:
        results["gtsam_s"] = None
        results["ratio_gtsam_over_ours_euler"] = None
        return results
    t = _best_of(loop, 1, "cpu") * args.intervals / n_gtsam
    results["gtsam_s"] = t
    results["gtsam_timed_intervals"] = n_gtsam
    results["ratio_gtsam_over_ours_euler"] = t / results["ours_euler_s"]
    results["ratio_gtsam_over_ours_midpoint"] = t / results["ours_midpoint_s"]
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--intervals", type=int, default=10_000)
    parser.add_argument("--samples", type=int, default=11, help="samples per interval (incl. both ends)")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--gtsam-intervals", type=int, default=None, help="time GTSAM on this many and scale")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--out", type=Path, default=Path("out/bench/preintegration.json"))
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available; use --device cpu")
    report: dict[str, Any] = {
        "machine": platform.machine(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "load_average_1min": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
    }
    pre = report["preintegration"] = bench_preintegration(args)
    print(f"preintegration: {pre['intervals']} intervals x {pre['samples']} samples, device {pre['device']}, "
          f"{report['threads']} torch threads, load average {report['load_average_1min']:.1f} "
          f"on {report['cpu_count']} cores")
    print(f"{'method':<38}{'time [ms]':>12}{'per interval [us]':>20}")
    rows = [
        ("ours, euler, float64 (batched)", pre["ours_euler_s"]),
        ("ours, midpoint, float64 (batched)", pre["ours_midpoint_s"]),
        ("ours, midpoint, float32 (batched)", pre["ours_midpoint_float32_s"]),
    ]
    if pre.get("gtsam_s") is not None:
        rows.append((f"GTSAM loop ({pre['gtsam_timed_intervals']} timed, scaled)", pre["gtsam_s"]))
    for label, secs in rows:
        print(f"{label:<38}{secs * 1e3:>12.2f}{secs / pre['intervals'] * 1e6:>20.3f}")
    if pre.get("gtsam_s") is not None:
        print(f"ratio GTSAM / ours: euler {pre['ratio_gtsam_over_ours_euler']:.1f}x, "
              f"midpoint {pre['ratio_gtsam_over_ours_midpoint']:.1f}x")
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
