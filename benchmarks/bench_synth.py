"""Benchmark: synthetic rendering speed (RGB + GT depth frames/s) and full `synth` bag writing.

Usage: ``.venv/bin/python -m benchmarks.bench_synth [--width 640] [--height 192] [--frames 20]
[--seeds 0 1] [--world default|randomized|heldout] [--quick] [--out out/bench/synth.json]``

``--quick`` runs only the single-thread row (and its 2-idle-core estimate), which is what the
before/after comparison of the worlds in docs/SYNTHETIC.md uses.

Rows: one process with 1 torch thread, one process with 2 threads, two single-thread worker
processes (what ``dynadepth synth`` uses by default), the same without supersampling (reference:
how much the silhouette supersampling costs), and the whole bag writer (render + IMU + CDR + mcap)
with two workers. The row "2 idle cores" is an estimate, 2 x the frames per CPU-second of the
single-thread process (what two workers give when nothing else runs); the wall-clock rows depend on
the machine load. ``ratio`` is frames/s over the 15 frames/s target. The machine load at the start
is printed because other processes on a shared 2-core machine change the numbers a lot.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from dynadepth_core.data.synthetic.drive import DriveConfig, SyntheticDrive, write_bag
from dynadepth_core.files import write_json_atomic

TARGET_FPS = 15.0


def render_fps(cfg: DriveConfig, threads: int, workers: int) -> tuple[float, float]:
    """(wall-clock frames/s, frames per CPU-second of this process) rendering every frame of
    ``cfg`` after one warm-up frame. The CPU figure is only meaningful without workers: it is what
    one core delivers when nothing else runs on it."""
    torch.set_num_threads(threads)
    drive = SyntheticDrive(cfg)
    stamps, times = drive.frame_times()
    drive.render_frame(0, int(stamps[0]), float(times[0]))
    t, c = time.perf_counter(), time.process_time()
    n = sum(1 for _ in drive.frames(workers=workers))
    return n / (time.perf_counter() - t), n / max(time.process_time() - c, 1e-9)


def bag_fps(cfg: DriveConfig, workers: int) -> float:
    """Frames/s of the whole `synth` bag writing (render + IMU + serialisation + storage)."""
    torch.set_num_threads(1)
    drive = SyntheticDrive(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        write_bag(drive, Path(tmp) / "bag", progress=False, workers=workers)
        return cfg.frames / (time.perf_counter() - t)


def main() -> None:
    """Run the benchmark, print a table and write JSON atomically."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--world", choices=("default", "randomized", "heldout"), default="default")
    ap.add_argument("--quick", action="store_true", help="only the 1-process, 1-thread row")
    ap.add_argument("--out", type=Path, default=Path("out/bench/synth.json"))
    args = ap.parse_args()
    load = os.getloadavg()[0]
    rows: list[dict[str, Any]] = []
    cases = [
        ("1 process, 1 thread", 1, 1, 2),
        ("1 process, 2 threads", 2, 1, 2),
        ("2 workers x 1 thread", 1, 2, 2),
        ("2 workers, no supersampling", 1, 2, 1),
    ]
    if args.quick:
        cases = cases[:1]
    for seed in args.seeds:
        base = {"seed": seed, "frames": args.frames, "width": args.width, "height": args.height, "world": args.world}
        for name, threads, workers, ss in cases:
            cfg = DriveConfig(**base, supersample=ss)  # type: ignore[arg-type]
            fps, cpu_fps = render_fps(cfg, threads, workers)
            rows.append({"case": f"render: {name}", "seed": seed, "fps": fps, "ratio": fps / TARGET_FPS})
            if threads == 1 and workers == 1:
                est = 2 * cpu_fps  # two single-thread workers on two otherwise idle cores
                rows.append(
                    {
                        "case": "render: 2 idle cores (2 x frames/CPU-s)",
                        "seed": seed,
                        "fps": est,
                        "ratio": est / TARGET_FPS,
                        "estimate": True,
                    }
                )
        if args.quick:
            continue
        fps = bag_fps(DriveConfig(**base), workers=2)  # type: ignore[arg-type]
        rows.append({"case": "synth bag (mcap, 2 workers)", "seed": seed, "fps": fps, "ratio": fps / TARGET_FPS})
    print(
        f"synthetic rendering ({args.world} world) at {args.width}x{args.height}, {args.frames} frames, "
        f"load avg at start {load:.2f}"
    )
    print(f"{'case':<42} {'seed':>4} {'frames/s':>9} {'x target':>9}")
    for r in rows:
        print(f"{r['case']:<42} {r['seed']:>4} {r['fps']:>9.2f} {r['ratio']:>9.2f}")
    result = {
        "benchmark": "synth",
        "target_fps": TARGET_FPS,
        "world": args.world,
        "size": [args.width, args.height],
        "frames": args.frames,
        "load_avg_start": load,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "torch": torch.__version__,
        "rows": rows,
    }
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
