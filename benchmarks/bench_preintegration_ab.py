"""Benchmark: preintegration before vs after the structure-of-arrays rewrite vs a GTSAM loop, one run.

Usage: ``.venv/bin/python -m benchmarks.bench_preintegration_ab [--intervals 10000] [--samples 11]
[--threads 1] [--repeats 5] [--before-rev 10f1108~1] [--out out/bench/preintegration_ab.json]``

"before" is ``dynadepth_core/imu/preintegration.py`` as of ``--before-rev`` (read with ``git show``
and imported from a temp file, so this needs the git checkout), "after" the current module. Both
run on the same (B, N) float64 batch as ``benchmarks.bench_preintegration``; GTSAM is the same
Python loop over ``PreintegratedImuMeasurements.integrateMeasurement``. Repeats are interleaved
(before, after, GTSAM, before, ...) so that background load hits all three alike, and both the
wall time and the process CPU time (``time.process_time``: what the process itself spent, less
sensitive to other processes on a shared machine) are reported, best of ``--repeats``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from types import ModuleType
from typing import Any

import torch

from benchmarks.bench_preintegration import NOISE, make_batch
from benchmarks.common import gtsam_preintegration_loop
from dynadepth_core.files import write_json_atomic
from dynadepth_core.imu import preintegration as after_module

ROOT = Path(__file__).resolve().parents[1]


def load_before(rev: str) -> ModuleType:
    """The preintegration module as of git revision ``rev``, imported under another name."""
    try:
        src = subprocess.run(
            ["git", "show", f"{rev}:dynadepth_core/imu/preintegration.py"], cwd=ROOT, check=True,
            capture_output=True, text=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as err:
        raise SystemExit(f"cannot read the 'before' version at git rev {rev!r} ({err}); pass --before-rev") from err
    tmp = Path(tempfile.mkdtemp()) / "preintegration_before.py"
    tmp.write_text(src)
    spec = importlib.util.spec_from_file_location("preintegration_before", tmp)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--intervals", type=int, default=10_000)
    parser.add_argument("--samples", type=int, default=11)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--before-rev", default="10f1108~1", help="git revision of the 'before' version")
    parser.add_argument("--out", type=Path, default=Path("out/bench/preintegration_ab.json"))
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    before = load_before(args.before_rev)
    batch = make_batch(args.intervals, args.samples)
    bg = torch.full((3,), 1e-3, dtype=torch.float64)
    cases: dict[str, Callable[[], Any]] = {}
    for scheme in ("midpoint", "euler"):
        for label, mod in (("before", before), ("after", after_module)):
            cases[f"{label}_{scheme}"] = partial(mod.preintegrate_interval, batch, bg, bg, NOISE, scheme)
    loop = gtsam_preintegration_loop(batch, args.samples, NOISE)
    if loop is not None:
        cases["gtsam_loop"] = loop
    # Same numbers before and after (the rewrite must not change results).
    ref, new = cases["before_midpoint"](), cases["after_midpoint"]()
    max_rel = max(
        float((getattr(ref, f) - getattr(new, f)).abs().max() / getattr(ref, f).abs().max().clamp_min(1e-300))
        for f in ("delta_R", "alpha", "beta", "cov", "dR_dbg", "dalpha_dbg", "dalpha_dba", "dbeta_dbg", "dbeta_dba")
    )
    wall: dict[str, float] = {k: float("inf") for k in cases}
    cpu: dict[str, float] = {k: float("inf") for k in cases}
    load_start = os.getloadavg()[0]
    for _ in range(args.repeats):
        for name, fn in cases.items():
            t, c = time.perf_counter(), time.process_time()
            fn()
            wall[name] = min(wall[name], time.perf_counter() - t)
            cpu[name] = min(cpu[name], time.process_time() - c)
    report: dict[str, Any] = {
        "benchmark": "preintegration_ab", "intervals": args.intervals, "samples": args.samples,
        "threads": torch.get_num_threads(), "cpu_count": os.cpu_count(), "before_rev": args.before_rev,
        "load_average_1min_start": load_start, "load_average_1min_end": os.getloadavg()[0],
        "max_rel_diff_before_after": max_rel,
        "wall_s": wall, "cpu_s": cpu,
    }
    ratios: dict[str, float] = {}
    for scheme in ("midpoint", "euler"):
        for kind, times in (("wall", wall), ("cpu", cpu)):
            ratios[f"after_speedup_{scheme}_{kind}"] = times[f"before_{scheme}"] / times[f"after_{scheme}"]
            if loop is not None:
                ratios[f"gtsam_over_after_{scheme}_{kind}"] = times["gtsam_loop"] / times[f"after_{scheme}"]
                ratios[f"gtsam_over_before_{scheme}_{kind}"] = times["gtsam_loop"] / times[f"before_{scheme}"]
    report["ratios"] = ratios
    print(f"preintegration A/B: {args.intervals} intervals x {args.samples} samples, float64, "
          f"{report['threads']} torch thread(s), load average {load_start:.1f} on {os.cpu_count()} cores; "
          f"before = git {args.before_rev}; max relative difference {max_rel:.1e}")
    print(f"{'case':<20}{'wall ms':>10}{'cpu ms':>10}{'GTSAM/this (wall)':>19}{'(cpu)':>8}")
    for name in cases:
        g_w = wall["gtsam_loop"] / wall[name] if loop is not None else float("nan")
        g_c = cpu["gtsam_loop"] / cpu[name] if loop is not None else float("nan")
        print(f"{name:<20}{wall[name] * 1e3:>10.1f}{cpu[name] * 1e3:>10.1f}{g_w:>19.2f}{g_c:>8.2f}")
    print("after/before speed-up: " + ", ".join(
        f"{s} {ratios[f'after_speedup_{s}_wall']:.2f}x wall, {ratios[f'after_speedup_{s}_cpu']:.2f}x cpu"
        for s in ("midpoint", "euler")))
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
