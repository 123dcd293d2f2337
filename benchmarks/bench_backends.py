"""Benchmark: the estimator's candidate CPU inference backends side by side (depth + pose nets per frame).

Usage: ``.venv/bin/python -m benchmarks.bench_backends [--presets paper cpu] [--repeats 5] [--backends ...]
[--threads N] [--parallel] [--isolate] [--out out/bench/fast_backends.json]``

Times every backend of ``dynadepth_core.estimator.fast_backends`` on the same inputs, interleaved
(background load hits all alike), best of ``--repeats``, and reports the depth difference to fp32
(mean relative) so that a faster path that changes the depth is visible. ``--isolate`` runs every
backend in its own process beside its own eager fp32 baseline; ``--parallel`` also times the pose
net in a second thread beside the depth net (``EstimatorConfig.parallel_nets``).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from dynadepth_core.estimator.fast_backends import BACKENDS, FrameFns, make_backend
from dynadepth_core.files import write_json_atomic
from dynadepth_core.nets import build_model, preset_config


def bench(presets: list[str], backends: list[str], repeats: int, parallel: bool = False) -> dict[str, Any]:
    """Per-frame time (depth of frame k+1 + pose of (k, k+1)) of each backend, interleaved.

    ``parallel``: also time each backend with the pose net in a second thread beside the depth net
    (what ``EstimatorConfig.parallel_nets`` does), reported as ``parallel_ms``.
    """
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1) if parallel else None
    out: dict[str, Any] = {}
    for preset in presets:
        cfg = preset_config(preset)
        torch.manual_seed(0)
        model = build_model(cfg).eval()
        size = (cfg.height, cfg.width)
        img_a, img_b = torch.rand(1, 3, *size), torch.rand(1, 3, *size)
        fns: dict[str, FrameFns] = {}
        errors: dict[str, str] = {}
        build_s: dict[str, float] = {}
        for name in backends:
            t = time.perf_counter()
            try:
                fns[name] = make_backend(name, model, size)
                fns[name][0](img_b), fns[name][1](img_a, img_b)  # warm-up (oneDNN primitive creation)
            except Exception as err:  # report and go on: one failing exporter must not hide the others
                errors[name] = f"{type(err).__name__}: {err}"[:300]
                fns.pop(name, None)
            build_s[name] = time.perf_counter() - t
        ref_depth = fns["eager_fp32"][0](img_b) if "eager_fp32" in fns else None
        best = {name: float("inf") for name in fns}
        best_par = dict(best)
        for _ in range(repeats):
            for name, (dfn, pfn) in fns.items():
                t = time.perf_counter()
                dfn(img_b)
                pfn(img_a, img_b)
                best[name] = min(best[name], time.perf_counter() - t)
                if pool is not None:
                    t = time.perf_counter()
                    pose_future = pool.submit(pfn, img_a, img_b)
                    dfn(img_b)
                    pose_future.result()
                    best_par[name] = min(best_par[name], time.perf_counter() - t)
        rows: dict[str, Any] = {}
        for name in fns:
            row: dict[str, Any] = {"ms": best[name] * 1e3, "fps": 1.0 / best[name], "build_s": build_s[name]}
            if pool is not None:
                row["parallel_ms"] = best_par[name] * 1e3
            if ref_depth is not None:
                d = fns[name][0](img_b).float()
                row["depth_mean_rel_diff_vs_fp32"] = float(((d - ref_depth).abs() / ref_depth).mean())
                row["speedup_vs_eager_fp32"] = best["eager_fp32"] / best[name] if "eager_fp32" in best else None
            rows[name] = row
        out[preset] = {"size": list(size), "rows": rows, "errors": errors}
    return out


def _bench_isolated(args: argparse.Namespace) -> dict[str, Any]:
    """Run every (preset, backend) in a fresh process next to its own eager fp32 baseline."""
    import subprocess
    import sys

    res: dict[str, Any] = {}
    for preset in args.presets:
        merged: dict[str, Any] = {"rows": {}, "errors": {}, "isolated": True}
        for name in [b for b in args.backends if b != "eager_fp32"] or ["eager_fp32"]:
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "r.json"
                cmd = [sys.executable, "-m", "benchmarks.bench_backends", "--presets", preset,
                       "--backends", name, "--repeats", str(args.repeats), "--out", str(out)]
                if args.threads:
                    cmd += ["--threads", str(args.threads)]
                if args.parallel:
                    cmd.append("--parallel")
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode != 0 or not out.exists():
                    merged["errors"][name] = proc.stderr[-300:]
                    continue
                r = json.loads(out.read_text())["presets"][preset]
            merged["size"] = r["size"]
            merged["errors"].update(r["errors"])
            if name in r["rows"]:
                merged["rows"][name] = r["rows"][name]
            merged["rows"][f"eager_fp32 (with {name})"] = r["rows"]["eager_fp32"]
        res[preset] = merged
    return res


def main(argv: list[str] | None = None) -> int:
    """CLI: time the backends, print a table, write JSON atomically."""
    parser = argparse.ArgumentParser(description="depth + pose nets per frame: candidate CPU backends side by side")
    parser.add_argument("--presets", nargs="+", default=["paper", "cpu"], choices=["paper", "cpu"])
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=list(BACKENDS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--isolate", action="store_true",
                        help="each backend in its own process (with its own fp32 baseline): one runtime's "
                        "spinning worker threads (OpenMP, ONNX Runtime) then cannot slow down the next")
    parser.add_argument("--parallel", action="store_true",
                        help="also time the pose net in a second thread beside the depth net (parallel_nets)")
    parser.add_argument("--out", type=Path, default=Path("out/bench/fast_backends.json"))
    args = parser.parse_args(argv)
    if "eager_fp32" not in args.backends:
        args.backends.insert(0, "eager_fp32")
    if args.threads:
        torch.set_num_threads(args.threads)
    load0 = os.getloadavg()[0]
    res = _bench_isolated(args) if args.isolate else bench(args.presets, args.backends, args.repeats, args.parallel)
    report = {"benchmark": "fast_backends", "threads": torch.get_num_threads(), "torch": torch.__version__,
              "load_average_1min_start": load0, "load_average_1min_end": os.getloadavg()[0], "presets": res}
    print(f"depth + pose per frame, {report['threads']} threads, load {load0:.1f} -> {os.getloadavg()[0]:.1f}")
    print(f"{'preset':<7}{'backend':<28}{'ms':>9}{'frames/s':>10}{'vs fp32':>9}{'depth rel diff':>16}{'build s':>9}"
          + (f"{'parallel ms':>13}" if args.parallel else ""))
    for preset, r in res.items():
        for name, row in r["rows"].items():
            speedup = row.get("speedup_vs_eager_fp32") or 0.0
            print(f"{preset:<7}{name:<28}{row['ms']:>9.1f}{row['fps']:>10.2f}{speedup:>9.2f}"
                  f"{row.get('depth_mean_rel_diff_vs_fp32', float('nan')):>16.2e}{row['build_s']:>9.1f}"
                  + (f"{row.get('parallel_ms', float('nan')):>13.1f}" if args.parallel else ""))
        for name, err in r["errors"].items():
            print(f"{preset:<7}{name:<28} failed: {err}")
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
