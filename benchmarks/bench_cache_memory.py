"""Benchmark: the training cache's memory (resident set growth per cached sample), the cache as it is
against the cache before 2026-12-25 (float images converted per sample, no heap trim), in one run.

Usage: ``.venv/bin/python -m benchmarks.bench_cache_memory [--bag PATH ...] [--samples 500]
[--height 96] [--width 320] [--out out/bench/cache_memory.json]``

Each way runs in a fresh child process (so the two heaps do not share freed memory): open the bags
at the model size, cache the first ``--samples`` triplets, report the growth of the resident set
(``/proc/self/statm``) over the dataset already opened, per sample, against the images' own bytes
(3 x 3 x H x W uint8). Without ``--bag`` it renders one default-world drive (``dynadepth synth``,
250 frames at 320x96, the recipe's format) into a temp directory. Linux only (``/proc``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from dynadepth_core.files import write_json_atomic

WAYS = ("cache", "before")


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def child(way: str, bags: list[str], samples: int, height: int, width: int) -> dict[str, Any]:
    """Cache ``samples`` triplets one ``way`` and measure (runs in its own process)."""
    import dataclasses

    import torch

    from dynadepth_core.training.data import CachedDataset, open_bag_dataset

    torch.set_num_threads(1)
    base = open_bag_dataset(bags, height, width, with_gt=False)
    n = min(samples, len(base))  # type: ignore[arg-type]
    base[0]  # open the readers before the baseline reading
    before = _rss_bytes()
    t = time.perf_counter()
    if way == "cache":
        cache: Any = CachedDataset(base, drop_gt_depth=True, show_progress=False, limit=n)
    else:  # the cache before 2026-12-25: float images from the bag, converted to uint8 per sample
        cache = [dataclasses.replace(item, images=(item.images.clamp(0, 1) * 255.0).round().to(torch.uint8))
                 for item in (base[i] for i in range(n))]
    seconds = time.perf_counter() - t
    grown = _rss_bytes() - before
    image_bytes = 3 * 3 * height * width
    return {"way": way, "samples": n, "rss_growth_mb": grown / 1e6, "per_sample_mb": grown / n / 1e6,
            "image_mb_per_sample": image_bytes / 1e6, "ratio_to_images": grown / n / image_bytes,
            "seconds": seconds, "kept": len(cache)}


def _render(tmp: Path) -> list[str]:
    bag = tmp / "drive"
    subprocess.run([sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--world", "default", "--seed", "1",
                    "--frames", "250", "--width", "320", "--height", "96", "--out", str(bag)],
                   check=True, stdout=subprocess.DEVNULL)
    return [str(bag)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bag", nargs="*", default=None, help="bags to cache (default: one rendered drive)")
    parser.add_argument("--samples", type=int, default=500)
    parser.add_argument("--height", type=int, default=96)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--out", type=Path, default=Path("out/bench/cache_memory.json"))
    parser.add_argument("--child", choices=WAYS, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child, args.bag, args.samples, args.height, args.width)))
        return 0
    if not Path("/proc/self/statm").exists():
        raise SystemExit("bench_cache_memory reads /proc/self/statm: run it on Linux")
    with tempfile.TemporaryDirectory() as tmp:
        bags = args.bag or _render(Path(tmp))
        rows = []
        for way in WAYS:
            out = subprocess.run([sys.executable, "-m", "benchmarks.bench_cache_memory", "--child", way,
                                  "--bag", *bags, "--samples", str(args.samples), "--height", str(args.height),
                                  "--width", str(args.width)], check=True, capture_output=True, text=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"{'way':<11} {'samples':>7} {'RSS growth MB':>13} {'MB/sample':>9} {'x images':>8} {'s':>6}")
    for r in rows:
        print(f"{r['way']:<11} {r['samples']:>7} {r['rss_growth_mb']:>13.1f} {r['per_sample_mb']:>9.3f} "
              f"{r['ratio_to_images']:>8.2f} {r['seconds']:>6.1f}")
    now, before = rows
    print(f"before / now, RSS growth: {before['rss_growth_mb'] / max(now['rss_growth_mb'], 1e-9):.1f}x; "
          f"projected for the recipe's 6,100 samples: {6100 * before['per_sample_mb'] / 1e3:.1f} GB before, "
          f"{6100 * now['per_sample_mb'] / 1e3:.1f} GB now")
    write_json_atomic(args.out, {"rows": rows, "bags": bags, "cpu_count": os.cpu_count(),
                                 "loadavg": os.getloadavg()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
