"""Compare two or more ``benchmarks.eval_odometry --json`` results drive by drive (e.g. an old and a new
model on the same bags, degradations and estimator settings): one markdown table, a row per drive and
a column per figure, each cell the results' values in order.

Usage: ``python -m benchmarks.compare_odometry old=OLD.json new=NEW.json [--groups v=v5 s=s10]``

Figures per drive label (``s100``, ``s100_moving-objects``, ...): fused / pose-net / tracks / IMU-only RPE as
% of the step, fused drift (ATE / length, %), fused NEES and 1-sigma share, metric AbsRel and scale ratio (the
JSON's ``depth`` block, written by eval_odometry since 2026-12-25). ``--groups NAME=PREFIX``: also a mean row
over the labels that start with PREFIX, per degradation (``none`` = the clean drives).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from benchmarks.eval_odometry import named_bags

DEGRADES = ("moving-objects", "illumination")


def _pct(block: dict[str, Any] | None) -> float | None:
    if not block or block.get("rpe_trans_m") is None or not block.get("gt_step_m"):
        return None
    return 100.0 * float(block["rpe_trans_m"]) / float(block["gt_step_m"])


def figures(drive: dict[str, Any]) -> dict[str, float | None]:
    """The compared numbers of one drive of an eval_odometry JSON (None where it has none)."""
    ego = drive.get("ego_motion", {})
    fused = ego.get("fused") or {}
    depth = drive.get("depth") or {}
    metric = depth.get("metric") or {}
    scale = depth.get("scale_ratio") or {}
    within = fused.get("within_sigma") or {}
    return {
        "fused %": _pct(fused), "pose_net %": _pct(ego.get("pose_net")), "tracks %": _pct(ego.get("vision")),
        "imu %": _pct(ego.get("imu")), "fused drift %": fused.get("drift_ate_pct"), "fused NEES": fused.get("nees"),
        "fused ≤1σ": within.get("1sigma"), "metric AbsRel": metric.get("abs_rel"), "scale": scale.get("mean"),
    }


def degrade_of(label: str) -> str:
    """The degradation a drive label carries (``none`` for a clean drive)."""
    return next((d for d in DEGRADES if label.endswith("_" + d)), "none")


def _mean(values: list[float | None]) -> float | None:
    got = [v for v in values if v is not None and math.isfinite(v)]
    return sum(got) / len(got) if got else None


def build_table(results: dict[str, dict[str, Any]], groups: dict[str, str]) -> str:
    """Markdown: one row per drive label (and group mean), one column per figure and result."""
    names = list(results)
    labels: list[str] = []
    for r in results.values():
        labels += [k for k in r["drives"] if k not in labels]
    per = {n: {k: figures(d) for k, d in results[n]["drives"].items()} for n in names}
    keys = list(figures({}))
    rows: list[tuple[str, dict[str, dict[str, float | None]]]] = [
        (label, {n: per[n].get(label, dict.fromkeys(keys)) for n in names}) for label in labels]
    for gname, prefix in groups.items():
        for deg in ("none", *DEGRADES):
            members = [k for k in labels if k.startswith(prefix) and degrade_of(k) == deg]
            if members:
                tag = f"{gname} mean" + ("" if deg == "none" else f" ({deg})")
                rows.append((tag, {n: {key: _mean([per[n].get(m, {}).get(key) for m in members]) for key in keys}
                                   for n in names}))
    head = "| drive | " + " | ".join(f"{k} ({' / '.join(names)})" for k in keys) + " |"
    out = [head, "|" + "---|" * (len(keys) + 1)]
    for label, vals in rows:
        cells = [" / ".join("–" if vals[n][k] is None else f"{vals[n][k]:.3f}" if "AbsRel" in k or k == "scale"
                            else f"{vals[n][k]:.2f}" for n in names) for k in keys]
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def _groups(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, prefix = item.partition("=")
        if not sep or not name or not prefix:
            raise SystemExit(f"compare_odometry: --groups {item!r}: write NAME=LABEL_PREFIX")
        out[name] = prefix
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="+", help="NAME=eval_odometry JSON, or the JSON (named by its file name)")
    parser.add_argument("--groups", nargs="*", default=[], help="NAME=LABEL_PREFIX: mean rows")
    args = parser.parse_args(argv)
    results = {}
    for name, path in named_bags(args.results):
        if not path.is_file():
            raise SystemExit(f"compare_odometry: no file {path}: run benchmarks.eval_odometry --json {path} first")
        results[name] = json.loads(path.read_text())
    print(build_table(results, _groups(args.groups)), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
