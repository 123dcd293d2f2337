"""Benchmark: per-frame cost of ``estimator.visual_translation: tracks`` beside the depth net's.

Usage: ``.venv/bin/python -m benchmarks.bench_tracks [--pairs 30] [--sizes 96x320 192x640] [--threads 1]``

Per image size, in one process: ``geometry.tracks.pair_translation`` (corner detection, forward-backward
Lucas-Kanade, the robust translation solve) on textured image pairs 1-4 px apart (a car at ~10 m/s and
10 Hz seen by a 320-640 px camera), and the forward pass of the CPU-preset depth net (random weights,
fp32 eager: the same FLOPs as a trained one) at the same size; mean / p95 milliseconds and the ratio.
The estimator runs the tracks on the network's input images (the shipped model's 320x96 whatever the
camera's size), so the first size is the node's cost.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch

from dynadepth_core.geometry.tracks import TrackOptions, pair_translation
from dynadepth_core.nets.model import build_model, preset_config


def _texture(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """A street-like RGB texture: blobs and edges at several scales."""
    img = np.zeros((h, w), np.float32)
    for scale in (4, 16, 64):
        small = rng.random((max(h // scale, 2), max(w // scale, 2))).astype(np.float32)
        img += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    img = (img - img.min()) / (np.ptp(img) + 1e-9)
    return np.repeat(img[..., None], 3, axis=2)


def _ms(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples) * 1e3
    return float(a.mean()), float(np.percentile(a, 95))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=30)
    ap.add_argument("--sizes", nargs="+", default=["96x320", "192x640"], help="HxW")
    ap.add_argument("--threads", type=int, default=1, help="torch / OpenCV threads")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    rng = np.random.default_rng(0)
    print(f"tracks vs depth net per frame, {args.pairs} pairs, {args.threads} thread(s)")
    print("| size | tracks mean / p95 [ms] | depth net mean / p95 [ms] | tracks / net |")
    print("|---|---|---|---|")
    for size in args.sizes:
        h, w = (int(v) for v in size.lower().split("x"))
        K = np.array([[0.58 * w, 0.0, w / 2], [0.0, 1.92 * h, h / 2], [0.0, 0.0, 1.0]])
        depth = np.full((h, w), 10.0, np.float32)
        model = build_model(preset_config("cpu", height=h, width=w)).eval()
        x = torch.rand(1, 3, h, w)
        with torch.inference_mode():
            model.predict_depth(x)
        t_tracks, t_net = [], []
        for _ in range(args.pairs):
            a = _texture(h, w, rng)
            shift = rng.uniform(1.0, 4.0, 2) * rng.choice([-1, 1], 2)
            b = cv2.warpAffine(a, np.array([[1, 0, shift[0]], [0, 1, shift[1]]], np.float32), (w, h),
                               borderMode=cv2.BORDER_REFLECT)
            t0 = time.perf_counter()
            est = pair_translation(a, b, depth, K, np.eye(3), "b", None, TrackOptions())
            t_tracks.append(time.perf_counter() - t0)
            if est is None:
                raise SystemExit(f"{size}: the tracks gave no estimate on a textured pair; the benchmark is broken")
            t0 = time.perf_counter()
            with torch.inference_mode():
                model.predict_depth(x)
            t_net.append(time.perf_counter() - t0)
        (tm, tp), (nm, npc) = _ms(t_tracks), _ms(t_net)
        print(f"| {w}x{h} | {tm:.1f} / {tp:.1f} | {nm:.1f} / {npc:.1f} | {tm / nm:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
