"""Run every benchmark section and collect ``out/bench/*.json`` into one table.

Usage: ``.venv/bin/python -m benchmarks.run_all [--only NAME ...] [--skip NAME ...] [--quick]
[--device cpu|cuda] [--collect-only] [--timeout 1800] [--out-dir out/bench]``

Each section is one benchmark script run as its own process (``python -m benchmarks.<script>``:
a fresh interpreter, so one section's threads, caches and memory do not bias the next) with the
arguments listed in :data:`SECTIONS` (``--quick``: smaller runs for a smoke test). Sections whose
script is not in the checkout (e.g. the 5-minute soak before it lands) are reported as
``missing``, a failing one as ``failed`` with its exit code and the tail of its output; the others
still run. Afterwards every JSON in ``--out-dir`` is read and its headline numbers (and the issue
#9 targets where one applies) go into one table, printed and written as ``summary.md`` and
``summary.json`` (atomically), together with the load average before/after each section: on a
shared machine the numbers are only comparable at similar load.

``--device cuda`` is passed to the sections that support it (preintegration, ekf, estimator,
flops); the node and training benchmarks run on the CPU either way.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dynadepth_core.files import write_text_atomic

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Section:
    """One benchmark script: its module, arguments (full and quick) and whether it takes --device."""

    name: str
    module: str
    args: tuple[str, ...] = ()
    quick: tuple[str, ...] = ()
    device: bool = False
    extra: dict[str, str] = field(default_factory=dict)


SECTIONS: tuple[Section, ...] = (
    Section("preintegration", "bench_preintegration", ("--threads", "1"), ("--threads", "1", "--intervals", "2000"),
            device=True),
    Section("preintegration_ab", "bench_preintegration_ab", ("--threads", "1"),
            ("--threads", "1", "--intervals", "2000", "--repeats", "2")),
    Section("ekf", "bench_ekf", (), ("--repeats", "5"), device=True),
    Section("flops", "bench_flops", (), ("--repeats", "2"), device=True),
    Section("estimator", "bench_estimator", (), ("--frames", "4", "--warmup", "1"), device=True),
    Section("node", "bench_node", (), ("--seconds", "6", "--warmup", "4")),
    Section("node_cpu_60hz", "bench_node",  # the CPU preset's capacity: a 30 Hz camera caps it at 30 frames/s
            ("--configs", "cpu:fp32:eager", "cpu:auto", "--camera-hz", "60", "--out", "{out}/node_cpu_60hz.json"),
            ("--configs", "cpu:auto", "--camera-hz", "60", "--seconds", "6", "--warmup", "4",
             "--out", "{out}/node_cpu_60hz.json")),
    Section("node_imu_1khz", "bench_node",
            ("--configs", "cpu:auto", "--imu-hz", "1000", "--seconds", "30", "--out", "{out}/node_imu_1khz.json"),
            ("--configs", "cpu:auto", "--imu-hz", "1000", "--seconds", "8", "--out", "{out}/node_imu_1khz.json")),
    Section("soak", "soak_node", ("--duration", "300", "--json", "{out}/soak_node.json"),
            ("--duration", "30", "--json", "{out}/soak_node.json")),
    Section("synth", "bench_synth", (), ("--frames", "6", "--seeds", "0")),
    Section("dataset", "bench_dataset", (), ("--frames", "40", "--samples", "20")),
    Section("cache_memory", "bench_cache_memory", (), ("--samples", "100")),
    Section("kitti2bag", "bench_kitti2bag", (), ("--frames", "10")),
    Section("training", "bench_training", (),  # this tree vs 08b8010 on a synth drive, train_cpu.yaml settings
            ("--steps", "1", "--rounds", "1", "--height", "64", "--width", "128", "--no-compile",
             "--interleave", "2")),
)


def run_section(sec: Section, quick: bool, device: str, out_dir: Path, timeout: float) -> dict[str, Any]:
    """Run one section as ``python -m benchmarks.<module>``; returns its status record."""
    if not (ROOT / "benchmarks" / f"{sec.module}.py").exists():
        return {"section": sec.name, "status": "missing", "module": sec.module}
    args = [a.replace("{out}", str(out_dir)) for a in (sec.quick if quick else sec.args)]
    if "--out" not in args and "--json" not in args:  # every script's JSON goes to --out-dir
        args += ["--out", str(out_dir / f"{sec.module.removeprefix('bench_')}.json")]
    if sec.device and device != "cpu":
        args += ["--device", device]
    cmd = [sys.executable, "-m", f"benchmarks.{sec.module}", *args]
    record: dict[str, Any] = {"section": sec.name, "command": " ".join(cmd[1:]), "load_before": os.getloadavg()[0]}
    print(f"run_all: {sec.name}: {' '.join(cmd[1:])}", flush=True)
    t = time.monotonic()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        record.update(status="ok" if proc.returncode == 0 else "failed", returncode=proc.returncode)
        output = proc.stdout + proc.stderr
    except subprocess.TimeoutExpired as err:
        record.update(status="timeout", returncode=None)
        output = (err.stdout or b"").decode() if isinstance(err.stdout, bytes) else (err.stdout or "")
    record["seconds"] = time.monotonic() - t
    record["load_after"] = os.getloadavg()[0]
    record["output_tail"] = output[-3000:]
    print(output if record["status"] == "ok" else output[-3000:], flush=True)
    return record


Row = tuple[str, str, float | str, str]  # (section, metric, value, target)


def _get(d: Any, *path: Any) -> Any:
    for key in path:
        if isinstance(d, dict) and key in d:
            d = d[key]
        elif isinstance(d, list) and isinstance(key, int) and -len(d) <= key < len(d):
            d = d[key]
        else:
            return None
    return d


def _rows_node(d: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    for r in d.get("rows", []):
        tag = (f"{r['preset']} {r['size'][1]}x{r['size'][0]} {r['precision']}->{r.get('precision_used', '?')}"
               f":{r.get('backend_used', r.get('backend', '?'))} camera {r.get('camera_hz', 0):.0f} Hz")
        target = {"paper": ">= 10, p95 <= 150 ms", "cpu": ">= 25"}.get(r["preset"], "")
        baseline = r["precision"] == "fp32" and r.get("backend", "eager") == "eager"
        rows.append((tag, "frames/s", r["frames_per_s"], "baseline" if baseline else target))
        rows.append((tag, "latency p50 / p95 ms", f"{r['latency_p50_ms']:.0f} / {r['latency_p95_ms']:.0f}", ""))
        if r.get("ratio_vs_fp32") is not None and not baseline:
            rows.append((tag, "ratio vs fp32 eager", r["ratio_vs_fp32"], ">= 2 (paper)"))
        rows.append((tag, "IMU received / published", f"{r['imu_received_by_node']} / {r['imu_published']} "
                     f"at {r['imu_hz']:.0f} Hz", "0 lost"))
    return rows


def _rows_estimator(d: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    for r in d.get("nets", []):
        tag = f"{r['preset']} {r['size']} {r['precision']}"
        rows.append((tag, "nets ms mean", r["nets"]["mean_ms"], ""))
        rows.append((tag, "frames/s (estimator, no DDS)", r["fps"], ""))
        rows.append((tag, "speed-up vs fp32", r["speedup_vs_fp32"], ""))
    ie = d.get("imu_ekf", {})
    if ie:
        tag = f"IMU/EKF {ie.get('imu_hz', 0):.0f} Hz IMU, {ie.get('cam_hz', 0):.0f} Hz camera"
        rows.append((tag, "numpy ms/frame mean (p95)", f"{ie['numpy']['mean_ms']:.2f} ({ie['numpy']['p95_ms']:.2f})",
                     "well under 5"))
        w = ie.get("numpy_gnss_wheeled")
        if w:
            rows.append((tag, "numpy + GNSS, wheeled profile ms/frame mean (p95)",
                         f"{w['mean_ms']:.2f} ({w['p95_ms']:.2f})", "under 5"))
        rows.append((tag, "torch / numpy", ie.get("ratio_torch_over_numpy", float("nan")), ""))
        rows.append((tag, "feed_imu us/sample", ie.get("feed_imu_us", float("nan")), ""))
        o = ie.get("online_scale")
        if o:
            value = f"{o['mean_ms']:.2f} ({o['solving_mean_ms']:.1f})"
            rows.append((tag, "online_scale ms/interval mean (solving)", value, ""))
    return rows


def _rows_preintegration(d: dict[str, Any]) -> list[Row]:
    p = d.get("preintegration", {})
    tag = f"{p.get('intervals')} x {p.get('samples')}, {d.get('threads')} thread(s)"
    rows: list[Row] = [(tag, "ours midpoint ms", p.get("ours_midpoint_s", float("nan")) * 1e3, "")]
    if p.get("gtsam_s"):
        rows.append((tag, "GTSAM loop ms", p["gtsam_s"] * 1e3, ""))
        rows.append((tag, "GTSAM / ours (midpoint, wall)", p["ratio_gtsam_over_ours_midpoint"], ">= 20"))
    return rows


def _rows_preintegration_ab(d: dict[str, Any]) -> list[Row]:
    tag = f"{d['intervals']} x {d['samples']}, {d['threads']} thread(s)"
    r, w, c = d["ratios"], d["wall_s"], d["cpu_s"]
    rows: list[Row] = [
        (tag, "before / after midpoint cpu ms", f"{c['before_midpoint'] * 1e3:.0f} / {c['after_midpoint'] * 1e3:.0f}",
         ""),
        (tag, "before / after midpoint wall ms", f"{w['before_midpoint'] * 1e3:.0f} / {w['after_midpoint'] * 1e3:.0f}",
         ""),
        (tag, "after speed-up (cpu)", r["after_speedup_midpoint_cpu"], ""),
    ]
    if "gtsam_over_after_midpoint_cpu" in r:
        rows.append((tag, "GTSAM / after (cpu, wall)",
                     f"{r['gtsam_over_after_midpoint_cpu']:.2f}, {r['gtsam_over_after_midpoint_wall']:.2f}", ">= 20"))
    return rows


def _rows_flops(d: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    for name, f in d.get("flops", {}).items():
        rows.append((f"{name} {f['size'][1]}x{f['size'][0]}", "GFLOP/frame (depth + pose)", f["gflops_per_frame"], ""))
    thr = d.get("throughput", {})
    for kernel in ("matmul_2048", "conv3x3_64ch_96x320", "conv3x3_256ch_24x80"):
        if f"{kernel}_fp32_gflops" in thr:
            rows.append((kernel, f"GFLOP/s fp32 / {thr['low_precision_dtype']}",
                         f"{thr[f'{kernel}_fp32_gflops']:.0f} / {thr[f'{kernel}_low_gflops']:.0f}", ""))
    for name, n in d.get("nets", {}).items():
        rows.append((f"{name} nets", "ms fp32 / low (floor)",
                     f"{n['fp32_ms']:.0f} ({n.get('floor_fp32_ms', float('nan')):.0f}) / "
                     f"{n['low_ms']:.0f} ({n.get('floor_low_ms', float('nan')):.0f})", ""))
    return rows


def _rows_generic(d: Any) -> list[Row]:
    """Top-level numbers of a JSON we have no extractor for (and the first list of rows)."""
    rows: list[Row] = []
    if not isinstance(d, dict):
        return rows
    for k, v in d.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool) and "load" not in k:
            rows.append(("", k, v, ""))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for r in v[:12]:
                label = " ".join(str(x) for x in list(r.values())[:2] if isinstance(x, (str, int)))
                nums = [(kk, vv) for kk, vv in r.items() if isinstance(vv, (int, float)) and not isinstance(vv, bool)]
                for kk, vv in nums[:4]:
                    rows.append((label, kk, vv, ""))
        elif isinstance(v, dict):
            for kk, vv in list(v.items())[:8]:
                if isinstance(vv, (int, float)) and not isinstance(vv, bool):
                    rows.append((k, kk, vv, ""))
    return rows[:40]


def _rows_cases(d: dict[str, Any]) -> list[Row]:
    """Benchmarks with ``rows`` of ``{case, fps, ratio, ...}`` (synth) or ``results`` (dataset)."""
    rows: list[Row] = []
    for r in d.get("rows", []):
        label = f"{r.get('case', r.get('variant', r.get('storage', '')))}" + (
            f" (seed {r['seed']})" if "seed" in r else "")
        for key in ("fps", "frames_per_s", "samples_per_s", "mb_per_s", "ratio", "ratio_vs_fp32"):
            if isinstance(r.get(key), (int, float)):
                rows.append((label, key, r[key], ">= 15 fps" if key == "fps" and "target_fps" in d else ""))
    for r in d.get("results", []):
        label = Path(str(r.get("bag", ""))).name
        for key in ("getitem_samples_per_s", "sequential_decode_frames_per_s", "ratio_getitem_vs_decode", "index_s"):
            if isinstance(r.get(key), (int, float)):
                rows.append((label, key, r[key], ""))
        for workers, sps in (r.get("dataloader_samples_per_s") or {}).items():
            rows.append((label, f"DataLoader samples/s, {workers} workers", sps, ""))
    return rows or _rows_generic(d)


def _rows_training(d: dict[str, Any]) -> list[Row]:
    """bench_training: the rounds' rows and, with ``--interleave``, each case's median turn ratio (the steadier
    figure; issue #17's target is >= 2x for this tree's bf16 against 08b8010 as configured)."""
    rows = _rows_cases(d)
    for case, r in (d.get("interleaved") or {}).items():
        rows.append((f"{case} interleaved", "samples/s (median turn)", r["samples_per_s"], ""))
        rows.append((f"{case} interleaved", "median turn ratio", r["median_turn_ratio"],
                     ">= 2x" if case.startswith("new:bf16") else ""))
    return rows


def _rows_fast_backends(d: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    for preset, p in d.get("presets", {}).items():
        for name, r in p.get("rows", {}).items():
            rows.append((f"{preset} {name}", "ms per frame (depth + pose)", r["ms"], ""))
            if r.get("speedup_vs_eager_fp32") is not None and not name.startswith("eager_fp32"):
                rows.append((f"{preset} {name}", "x eager fp32", r["speedup_vs_eager_fp32"], ""))
    return rows


def _rows_soak(d: dict[str, Any]) -> list[Row]:
    tag = f"{d.get('duration_s', 0):.0f} s, camera {d.get('camera_hz')} Hz, IMU {d.get('imu_hz')} Hz"
    return [
        (tag, "IMU sent / received / lost", f"{d.get('imu_sent')} / {d.get('imu_received')} / {d.get('imu_lost')}",
         "0 lost"),
        (tag, "RSS growth MB", d.get("rss_growth_mb", float("nan")), "< 50"),
        (tag, "depth frames received", d.get("depth_received", float("nan")), ""),
        (tag, "filter resets", _get(d, "diagnostics", "filter_resets") or "", ""),
    ]


EXTRACTORS: dict[str, Callable[[dict[str, Any]], list[Row]]] = {
    "node": _rows_node,
    "node_imu_1khz": _rows_node,
    "node_cpu_60hz": _rows_node,
    "estimator": _rows_estimator,
    "preintegration": _rows_preintegration,
    "preintegration_ab": _rows_preintegration_ab,
    "flops": _rows_flops,
    "synth": _rows_cases,
    "dataset": _rows_cases,
    "training": _rows_training,
    "kitti2bag": _rows_cases,
    "node_fast_backends": _rows_node,
    "fast_backends": _rows_fast_backends,
    "fast_backends_threads1": _rows_fast_backends,
    "fast_backends_threads2": _rows_fast_backends,
    "soak_node": _rows_soak,
    "soak_node_after_fix": _rows_soak,
}


def _load_of(d: dict[str, Any]) -> float | None:
    for key in ("load_average_1min", "load_average_1min_start", "load_avg_start", "load_average"):
        v = _get(d, key)
        if isinstance(v, (int, float)):
            return float(v)
    return None


def collect(out_dir: Path) -> tuple[list[dict[str, Any]], str]:
    """Headline rows of every ``*.json`` in ``out_dir`` (not the summary itself) and a markdown table."""
    rows: list[dict[str, Any]] = []
    for path in sorted(out_dir.glob("*.json")):
        if path.name in ("summary.json", "run_all.json"):
            continue
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            rows.append({"file": path.name, "case": "", "metric": "unreadable", "value": str(err), "target": ""})
            continue
        stamp = time.strftime("%Y-%m-%d %H:%M", time.gmtime(path.stat().st_mtime))
        load_1min = _load_of(data)
        try:
            extracted = EXTRACTORS.get(path.stem, _rows_generic)(data)
        except (KeyError, TypeError, IndexError) as err:  # a script changed its JSON: fall back
            extracted = [("", f"(extractor failed: {err!r})", "", ""), *_rows_generic(data)]
        for case, metric, value, target in extracted:
            rows.append({"file": path.name, "written_utc": stamp, "load_1min": load_1min, "case": case,
                         "metric": metric, "value": value, "target": target})
    lines = ["| file (written UTC, load) | case | metric | value | target |", "|---|---|---|---|---|"]
    last = None
    for r in rows:
        head = ""
        if r["file"] != last:
            load = f", load {r['load_1min']:.1f}" if isinstance(r.get("load_1min"), float) else ""
            head = f"{r['file']} ({r.get('written_utc', '')}{load})"
            last = r["file"]
        v = r["value"]
        value = f"{v:.3g}" if isinstance(v, float) else str(v)
        lines.append(f"| {head} | {r['case']} | {r['metric']} | {value} | {r['target']} |")
    return rows, "\n".join(lines) + "\n"


def _status_detail(r: dict[str, Any]) -> str:
    if r["status"] == "missing":
        return f" (benchmarks/{r['module']}.py not found)"
    return (f" (rc {r.get('returncode')}, {r.get('seconds', 0):.0f} s, load {r.get('load_before', 0):.1f} -> "
            f"{r.get('load_after', 0):.1f}): `{r.get('command', '')}`")


def main(argv: list[str] | None = None) -> int:
    names = [s.name for s in SECTIONS]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--only", nargs="+", choices=names, default=None)
    parser.add_argument("--skip", nargs="+", choices=names, default=[])
    parser.add_argument("--quick", action="store_true", help="small runs (smoke test of every section)")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--collect-only", action="store_true", help="only build the table from existing JSON")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per section")
    parser.add_argument("--out-dir", type=Path, default=Path("out/bench"))
    args = parser.parse_args(argv)
    out_dir = args.out_dir if args.out_dir.is_absolute() else ROOT / args.out_dir
    records: list[dict[str, Any]] = []
    if not args.collect_only:
        chosen = [s for s in SECTIONS if (args.only is None or s.name in args.only) and s.name not in args.skip]
        for sec in chosen:
            records.append(run_section(sec, args.quick, args.device, out_dir, args.timeout))
        write_text_atomic(out_dir / "run_all.json", json.dumps(
            {"platform": platform.platform(), "cpu_count": os.cpu_count(), "quick": args.quick,
             "device": args.device, "sections": records}, indent=2))
    rows, table = collect(out_dir)
    status = "".join(f"- {r['section']}: {r['status']}{_status_detail(r)}\n" for r in records)
    md = "# Benchmark summary\n\n" + (f"## Sections run\n\n{status}\n" if status else "") + "## Results\n\n" + table
    write_text_atomic(out_dir / "summary.md", md)
    write_text_atomic(out_dir / "summary.json", json.dumps({"sections": records, "rows": rows}, indent=2, default=str))
    print(md)
    print(f"wrote {out_dir / 'summary.md'} and {out_dir / 'summary.json'}")
    return 1 if any(r["status"] in ("failed", "timeout") for r in records) else 0


if __name__ == "__main__":
    raise SystemExit(main())
