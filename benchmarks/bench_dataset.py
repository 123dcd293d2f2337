"""Benchmark: BagDataset throughput (samples/s) per storage, image encoding and DataLoader workers.

Usage: ``.venv/bin/python -m benchmarks.bench_dataset [--bag PATH ...] [--frames 120] [--width 640]
[--height 192] [--out-size 192x640] [--samples 60] [--workers 0 2] [--out out/bench/dataset.json]``

Without ``--bag`` it writes toy bags (``dynadepth_core.data.toy_bag``: mcap + Image, sqlite3 +
Image, mcap + PNG CompressedImage) into a temp directory. For each bag it reports the index time
(one pass + interval checks + batched preintegration), random-access ``ds[i]`` samples/s, and
``DataLoader`` samples/s per worker count. The reference is a plain sequential read + decode of
every image of the bag (``frames/s``, the I/O + decode ceiling; DataLoader timings start after
the first batch, so worker start-up is excluded): a sample holds 3 images, so
``ratio = 3 * samples/s / frames/s`` near 1 means the dataset adds little over decoding.
Prints a table and writes JSON atomically.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.convert import compressed_to_rgb, image_msg_to_rgb
from dynadepth_core.data.dataset import BagDataset
from dynadepth_core.data.sample import collate
from dynadepth_core.data.schema import DEFAULT_TOPICS
from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag
from dynadepth_core.files import write_json_atomic


def sequential_decode_fps(bag: Path) -> float:
    """Frames/s of reading and decoding every colour image in bag order (the ceiling)."""
    with BagReader(bag) as r:
        topic = DEFAULT_TOPICS.image if DEFAULT_TOPICS.image in r.topics() else DEFAULT_TOPICS.image_compressed
        t = time.perf_counter()
        n = 0
        for _, _, msgtype, raw in r.raw_messages([topic]):
            msg = r.deserialize(raw, msgtype)
            compressed_to_rgb(msg) if msgtype.endswith("CompressedImage") else image_msg_to_rgb(msg)
            n += 1
        return n / (time.perf_counter() - t)


def bench_bag(bag: Path, out_hw: tuple[int, int], samples: int, workers: list[int]) -> dict[str, Any]:
    """Index time and samples/s for one bag."""
    t = time.perf_counter()
    ds = BagDataset(bag, *out_hw)
    index_s = time.perf_counter() - t
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(ds), size=min(samples, 4 * len(ds)))
    ds[int(idx[0])]  # open the reader outside the timing
    t = time.perf_counter()
    for i in idx:
        ds[int(i)]
    getitem_sps = idx.size / (time.perf_counter() - t)
    loader_sps: dict[str, float] = {}
    for w in workers:
        loader = DataLoader(ds, batch_size=4, shuffle=True, num_workers=w, persistent_workers=False, collate_fn=collate)
        n, t = 0, 0.0
        for i, batch in enumerate(loader):
            if i == 0:  # worker start-up and the first batch are not timed
                t = time.perf_counter()
                continue
            n += batch.images.shape[0]
            if n >= samples:
                break
        loader_sps[str(w)] = n / max(time.perf_counter() - t, 1e-9)
    fps = sequential_decode_fps(bag)
    return {
        "bag": str(bag), "samples_in_dataset": len(ds), "index_s": index_s, "getitem_samples_per_s": getitem_sps,
        "dataloader_samples_per_s": loader_sps, "sequential_decode_frames_per_s": fps,
        "ratio_getitem_vs_decode": 3 * getitem_sps / fps,
    }




def main() -> None:
    """Run the benchmark (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bag", type=Path, nargs="*", default=None, help="bags to read (default: generated toy bags)")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--out-size", default=None, help="HxW of the samples (default: the bag's size)")
    ap.add_argument("--samples", type=int, default=60, help="samples timed per measurement")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--out", type=Path, default=Path("out/bench/dataset.json"))
    args = ap.parse_args()
    torch.set_num_threads(max(1, (os.cpu_count() or 2) // 2))
    out_hw = tuple(int(x) for x in args.out_size.split("x")) if args.out_size else (args.height, args.width)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        bags = args.bag
        if not bags:
            bags = []
            for name, storage, comp in (("mcap_image", "mcap", None), ("sqlite3_image", "sqlite3", None),
                                        ("mcap_png", "mcap", "png")):
                spec = ToyBagSpec(frames=args.frames, width=args.width, height=args.height, storage=storage,
                                  compressed=comp)
                bags.append(write_toy_bag(Path(tmp) / name, spec))
        for bag in bags:
            results.append(bench_bag(bag, out_hw, args.samples, args.workers))  # type: ignore[arg-type]
    header = f"{'bag':<16} {'index s':>8} {'ds[i] /s':>9} " + " ".join(
        f"{'w=' + str(w) + ' /s':>9}" for w in args.workers) + f" {'decode fr/s':>12} {'ratio':>6}"
    print(f"BagDataset throughput, samples of 3 images at {out_hw[1]}x{out_hw[0]} ({platform.processor() or 'cpu'},"
          f" {os.cpu_count()} cores)")
    print(header)
    for r in results:
        loaders = " ".join(f"{r['dataloader_samples_per_s'][str(w)]:>9.1f}" for w in args.workers)
        print(f"{Path(r['bag']).name:<16} {r['index_s']:>8.2f} {r['getitem_samples_per_s']:>9.1f} {loaders} "
              f"{r['sequential_decode_frames_per_s']:>12.1f} {r['ratio_getitem_vs_decode']:>6.2f}")
    write_json_atomic(args.out, {"out_hw": out_hw, "frames": args.frames, "results": results, "cores": os.cpu_count()})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
