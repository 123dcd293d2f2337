"""Markdown tables from ``dynadepth eval --json`` files (how docs/RESULTS.md is filled in).

    python -m dynadepth_core.evaluation.tables out/results/dynadepth.json out/results/vision_only.json

prints, for the given result files (row label = file stem), the depth table (paper Tables 1-2:
median-scaled and metric, with the scale ratio), the ego-motion table (RPE, ATE, NEES and the
1/2/3-sigma shares for fused / pose net / IMU) and the per-axis translation table (paper Table 5).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.metrics import DEPTH_KEYS

__all__ = ["depth_table", "ego_motion_table", "main", "translation_table"]

_HEAD = ["AbsRel", "SqRel", "RMSE", "RMSE_log", "δ<1.25", "δ<1.25²", "δ<1.25³"]


def _f(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    return f"{value:.{digits}f}" if abs(value) >= 10 ** (-digits) or value == 0 else f"{value:.1e}"


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def depth_table(results: dict[str, dict[str, Any]]) -> str:
    """Depth metrics, one row per result and mode."""
    lines = [_row(["model", "mode", "Scale", *_HEAD]), "|" + "---|" * (3 + len(_HEAD))]
    for name, data in results.items():
        depth = data["depth"]
        ratio = depth["scale_ratio"]
        scale = "–" if ratio.get("mean") is None else f"{ratio['mean']:.3f} ± {ratio['std']:.3f}"
        for mode, label in (("median_scaled", "median-scaled"), ("metric", "metric")):
            lines.append(_row([name, label, scale, *[_f(depth[mode].get(k)) for k in DEPTH_KEYS]]))
    return "\n".join(lines)


def ego_motion_table(results: dict[str, dict[str, Any]]) -> str:
    """RPE / ATE / NEES per motion source."""
    head = ["model", "source", "RPE t [m]", "RPE r [deg]", "ATE SE(3) [m]", "drift ATE/len [%]", "end/len [%]",
            "NEES (ideal 6)", "≤1σ", "≤2σ", "≤3σ", "≤1σ per axis [rx ry rz tx ty tz]"]
    lines = [_row(head), "|" + "---|" * len(head)]
    for name, data in results.items():
        for source, block in data["ego_motion"].items():
            within = block.get("within_sigma") or {}
            axes = (block.get("within_sigma_per_axis") or {}).get("1sigma")
            lines.append(_row([name, source, _f(block.get("rpe_trans_m")), _f(block.get("rpe_rot_deg")),
                               _f(block.get("ate_m")), _f(block.get("drift_ate_pct"), 2),
                               _f(block.get("drift_end_pct"), 2), _f(block.get("nees"), 2),
                               *[_f(within.get(f"{k}sigma")) for k in (1, 2, 3)],
                               " ".join(f"{a:.2f}" for a in axes) if axes else "–"]))
    return "\n".join(lines)


def translation_table(results: dict[str, dict[str, Any]]) -> str:
    """Paper Table 5: mean |t| and mean variance per axis of the pose net's translation."""
    lines = [_row(["model", "", "axis-x", "axis-y", "axis-z"]), "|---|---|---|---|---|"]
    for name, data in results.items():
        block = (data.get("translation_uncertainty") or {}).get("vision")
        if not block:
            continue
        lines.append(_row([name, "mean abs t [m]", *[_f(v) for v in block["mean_abs_t_m"]]]))
        lines.append(_row([name, "mean var t [m²]", *[_f(v) for v in block["mean_var_t_m2"]]]))
    return "\n".join(lines)


def load_results(paths: Sequence[str | Path]) -> dict[str, dict[str, Any]]:
    """``{file stem: eval JSON}``; a missing or malformed file is an :class:`EvaluationError`."""
    out: dict[str, dict[str, Any]] = {}
    for path in map(Path, paths):
        try:
            out[path.stem] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise EvaluationError(f"cannot read eval result {path}: {err}") from err
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Print the three tables for the JSON files given on the command line."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print("usage: python -m dynadepth_core.evaluation.tables RESULT.json [RESULT.json ...]", file=sys.stderr)
        return 2
    try:
        results = load_results(args)
    except EvaluationError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print("### Depth\n\n" + depth_table(results) + "\n")
    print("### Ego-motion\n\n" + ego_motion_table(results) + "\n")
    print("### Translation magnitude and variance per axis (pose net)\n\n" + translation_table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
