"""``dynadepth eval --report DIR``: a self-contained HTML report with its PNG figures.

``DIR/index.html`` embeds every figure (base64), so the single file can be mailed around; the
PNGs are written beside it too (``depth_strip.png``, ``scale_ratio_hist.png``,
``trajectory_topview.png``, ``translation_uncertainty.png``, ``training_curves.png`` when a run
directory is given) together with ``eval.json``. Every file is written atomically.

:func:`write_image_report` is the report of ``dynadepth eval --image`` (single real images with
KITTI ground truth, :mod:`.image_eval`): the depth table per model and ground-truth kind, and a
strip image | prediction(s) | benchmark PNG | projected scan | error.

Training curves (paper Fig. 3) come from the trainer's CSV log in ``--run-dir``: any ``*.csv`` in
it (or one level below) with a step/epoch column, an AbsRel column (a name containing
``abs_rel``, validation preferred) and a mean ego-motion variance column (a name containing
``var`` or ``cov``); missing columns just leave that panel empty.
"""

from __future__ import annotations

import base64
import csv
import html
import math
import os
from pathlib import Path
from typing import Any

from dynadepth_core.evaluation import plots
from dynadepth_core.evaluation.metrics import DEPTH_KEYS
from dynadepth_core.evaluation.runner import MOTION_SOURCES, EvalRun
from dynadepth_core.evaluation.summary import motion_arrays
from dynadepth_core.files import write_bytes_atomic, write_json_atomic

__all__ = ["image_strip", "read_training_curves", "write_image_report", "write_report"]

_X_COLUMNS = ("step", "global_step", "iteration", "iter", "epoch")
_LABELS = {"abs_rel": "AbsRel", "sq_rel": "SqRel", "rmse": "RMSE", "rmse_log": "RMSE_log",
           "a1": "δ<1.25", "a2": "δ<1.25²", "a3": "δ<1.25³"}


def _float(text: str | None) -> float | None:
    try:
        value = float(text) if text not in (None, "") else None
    except ValueError:
        return None
    return value if value is not None and math.isfinite(value) else None


def _pick(columns: list[str], needles: tuple[str, ...], prefer: tuple[str, ...]) -> str | None:
    found = [c for c in columns if any(n in c.lower() for n in needles)]
    for p in prefer:
        for c in found:
            if p in c.lower():
                return c
    return found[0] if found else None


def _series(rows: list[dict[str, str]], x_col: str, col: str | None) -> tuple[list[float], list[float]]:
    if col is None:
        return [], []
    pairs = [(_float(r.get(x_col)), _float(r.get(col))) for r in rows]
    kept = [(a, b) for a, b in pairs if a is not None and b is not None]
    return [a for a, _ in kept], [b for _, b in kept]


def read_training_curves(run_dir: str | os.PathLike[str]) -> dict[str, Any] | None:
    """``{"x_label", "abs_rel": (xs, ys), "variance": {column: (xs, ys)}, "source", "columns"}`` or None.

    Reads the trainer's ``metrics.csv`` (columns ``step``, ``val_abs_rel``, ``ego_var_rot``,
    ``ego_var_trans``) or any CSV of similar shape; the file with the most values wins.
    """
    root = Path(run_dir)
    files = sorted(root.glob("*.csv")) + sorted(root.glob("*/*.csv"))
    best: dict[str, Any] | None = None
    for path in files:
        try:
            with path.open(newline="") as handle:
                rows = list(csv.DictReader(handle))
        except (OSError, csv.Error, UnicodeDecodeError):
            continue
        if not rows:
            continue
        columns = list(rows[0])
        x_col = next((c for x in _X_COLUMNS for c in columns if c.lower() == x), None)
        rel_col = _pick(columns, ("abs_rel", "absrel"), ("val", "metric"))
        # the trainer logs ego_var_rot and ego_var_trans; other logs may have one mean variance column
        var_cols = [c for c in columns if any(n in c.lower() for n in ("var", "cov")) and c != x_col][:3]
        if x_col is None or (rel_col is None and not var_cols):
            continue
        abs_rel = _series(rows, x_col, rel_col)
        variance = {c: _series(rows, x_col, c) for c in var_cols}
        found: dict[str, Any] = {"x_label": x_col, "abs_rel": abs_rel, "variance": variance, "source": str(path),
                                 "columns": {"abs_rel": rel_col, "variance": var_cols}}
        score = len(abs_rel[1]) + sum(len(v[1]) for v in variance.values())
        if best is None or score > best["_score"]:
            best = {**found, "_score": score}
    if best is None:
        return None
    best.pop("_score")
    return best


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}" if abs(value) >= 10 ** (-digits) or value == 0 else f"{value:.2e}"
    return html.escape(str(value))


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(v)}</td>" for v in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _depth_rows(name: str, depth: dict[str, Any]) -> list[list[Any]]:
    ratio = depth.get("scale_ratio", {})
    scale = None if ratio.get("mean") is None else f"{ratio['mean']:.3f} ± {ratio['std']:.3f}"
    return [[f"{name} ({mode})", scale, *[depth[mode].get(k) for k in DEPTH_KEYS]]
            for mode in ("median_scaled", "metric")]


def _html(summary: dict[str, Any], figures: dict[str, bytes], curves: dict[str, Any] | None) -> str:
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>DynaDepth evaluation</title><style>",
        "body{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}"
        "th{background:#eee}img{max-width:100%}code{background:#f4f4f4}",
        "</style></head><body><h1>DynaDepth evaluation</h1>",
        f"<p>bag <code>{html.escape(str(summary.get('bag')))}</code>, checkpoint "
        f"<code>{html.escape(str(summary.get('checkpoint')))}</code>, {summary['frames']} frames, "
        f"degradation <code>{html.escape(str(summary.get('degrade')))}</code>, ground-truth depth: "
        f"{html.escape(str(summary['depth'].get('gt_kind')))}.</p>",
        "<h2>Depth (paper Tables 1-2)</h2>",
    ]
    rows = _depth_rows("DynaDepth", summary["depth"])
    if "baseline" in summary:
        rows += _depth_rows("baseline", summary["baseline"]["depth"])
    parts.append(_table(["model", "scale", *[_LABELS[k] for k in DEPTH_KEYS]], rows))
    parts.append("<p>median-scaled: each image multiplied by median(gt)/median(pred); metric: no scaling at all. "
                 "Means over images; scale = mean ± std of the per-image ratio.</p>")
    ego = summary["ego_motion"]
    parts.append("<h2>Ego-motion</h2>")
    parts.append(_table(
        ["source", "RPE trans [m]", "RPE rot [deg]", "ATE SE(3) [m]", "ATE unaligned [m]",
         "mean NEES (6 dof, ideal 6)", "≤1σ (68.3%)", "≤2σ (95.4%)", "≤3σ (99.7%)"],
        [[s, ego[s].get("rpe_trans_m"), ego[s].get("rpe_rot_deg"), ego[s].get("ate_m"),
          ego[s].get("ate_unaligned_m"), ego[s].get("nees"),
          *[(ego[s].get("within_sigma") or {}).get(f"{k}sigma") for k in (1, 2, 3)]]
         for s in MOTION_SOURCES],
    ))
    notes = [f"{s}: {ego[s]['note']}" for s in MOTION_SOURCES if ego[s].get("note")]
    if notes:
        parts.append("<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>")
    unc = summary.get("translation_uncertainty") or {}
    table5 = [[f"{name}: {label}", *values[key]] for name, values in unc.items() if values
              for label, key in (("|t̄| [m]", "mean_abs_t_m"), ("σ̄²_t [m²]", "mean_var_t_m2"))]
    if table5:
        parts.append("<h2>Translation magnitude and variance per axis (paper Table 5)</h2>")
        parts.append(_table(["", "axis-x", "axis-y", "axis-z"], table5))
    captions = {
        "depth_strip.png": "image | prediction | ground truth | absolute relative error (metric)",
        "scale_ratio_hist.png": "per-image scale ratio median(gt)/median(pred) (paper Fig. 1b)",
        "online_scale.png": "online_scale: the net's scale, the scale measured from the sensors and applied, "
                            "and the published depth's",
        "trajectory_topview.png": "trajectory, top view: ground truth vs fused vs pose net vs IMU",
        "translation_uncertainty.png": "per-axis |t| and variance of the translation (paper Table 5)",
        "training_curves.png": "training: AbsRel and mean ego-motion variance (paper Fig. 3)",
    }
    for name, data in figures.items():
        b64 = base64.b64encode(data).decode("ascii")
        parts.append(f"<h3>{html.escape(captions.get(name, name))}</h3><img src='data:image/png;base64,{b64}' "
                     f"alt='{html.escape(name)}'><p><small>{html.escape(name)}</small></p>")
    if curves is not None:
        parts.append(f"<p><small>training log {html.escape(curves['source'])}, columns "
                     f"{html.escape(str(curves['columns']))}</small></p>")
    est = summary.get("estimator", {})
    parts.append("<h2>Estimator</h2>" + _table(list(est), [list(est.values())]))
    if summary.get("warnings"):
        parts.append("<h2>Warnings</h2><ul>" + "".join(f"<li>{html.escape(w)}</li>" for w in summary["warnings"])
                     + "</ul>")
    parts.append("</body></html>\n")
    return "".join(parts)


def write_report(run: EvalRun, summary: dict[str, Any], out_dir: str | os.PathLike[str],
                 run_dir: str | os.PathLike[str] | None = None) -> Path:
    """Render the figures and ``index.html`` into ``out_dir``; returns the HTML path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, bytes] = {}
    if run.samples:
        figures["depth_strip.png"] = plots.depth_strip(run.samples, run.options.max_depth)
    ratios = {"DynaDepth": run.depth.ratios}
    if run.baseline_depth is not None:
        ratios["baseline"] = run.baseline_depth.ratios
    figures["scale_ratio_hist.png"] = plots.scale_histogram(ratios)
    if run.online_scale is not None and run.depth.ratios:
        figures["online_scale.png"] = plots.online_scale(run.depth.ratios, run.scored_depth_scales)
    arrays = motion_arrays(run)
    if arrays is not None:
        positions = {"gt": arrays.T_w_gt[:, :3, 3]}
        steps = len(arrays.T_w_gt) - 1
        positions.update({s: arrays.T_w_est[s][:, :3, 3] for s in MOTION_SOURCES if arrays.bridged[s] < steps})
        figures["trajectory_topview.png"] = plots.trajectory_topview(positions)
    unc = {k: v for k, v in (summary.get("translation_uncertainty") or {}).items() if v}
    if unc:
        figures["translation_uncertainty.png"] = plots.translation_uncertainty(unc)
    curves = read_training_curves(run_dir) if run_dir is not None else None
    if curves is not None:
        figures["training_curves.png"] = plots.training_curves(
            curves["abs_rel"], curves["variance"], curves["x_label"]
        )
    for name, data in figures.items():
        write_bytes_atomic(out / name, data)
    write_json_atomic(out / "eval.json", summary)
    index = out / "index.html"
    write_bytes_atomic(index, _html(summary, figures, curves).encode("utf-8"))
    return index



_GT_TITLES = {"png": "KITTI ground truth (PNG) [m]", "velodyne": "raw Velodyne scan [m]"}


def image_strip(samples: list[Any], max_depth: float, names: tuple[str, str] = ("model", "baseline")) -> bytes:
    """Per image two rows: image | prediction | baseline (if any); each ground truth | abs. rel. error.

    All depth panels of one image share one colour scale; ground truth is dilated (sparse).
    """
    grid = []
    for sample in samples:
        first_gt = next(iter(sample.gt.values()), None)
        base, note = (None, "") if sample.baseline is None else plots.shown_scaled(sample.baseline, first_gt)
        vmax = plots.depth_vmax(sample.pred, *sample.gt.values(), max_depth=max_depth)
        top = [plots.Panel(str(sample.name), "image", sample.image),
               plots.Panel(f"{names[0]} [m]", "depth", sample.pred, vmax)]
        if base is not None:
            top.append(plots.Panel(f"{names[1]} [m]{note}", "depth", base, vmax))
        bottom = [plots.Panel(_GT_TITLES.get(kind, kind), "depth", gt, vmax) for kind, gt in sample.gt.items()]
        if sample.gt:
            kind, gt = next(iter(sample.gt.items()))
            bottom.append(plots.Panel(f"abs. rel. error vs {kind} ({names[0]}, metric)", "error",
                                      plots.abs_rel_error(sample.pred, gt)))
        grid += [top, bottom] if bottom else [top]
    return plots.panel_grid(grid, max_depth)


def write_image_report(run: Any, summary: dict[str, Any], out_dir: str | os.PathLike[str]) -> Path:
    """The report of an image run (:class:`~.image_eval.ImageEvalRun`) into ``out_dir``; returns the HTML path."""
    from dynadepth_core.evaluation.image_eval import depth_rows

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, bytes] = {}
    if run.samples:
        figures["depth_strip.png"] = image_strip(run.samples, run.options.max_depth)
    names = {"model": summary.get("checkpoint"), "baseline": (summary.get("baseline") or {}).get("checkpoint")}
    rows = [[f"{label}: {Path(str(names[label])).name}", kind, mode.replace("_", "-"),
             row["scale_ratio"]["mean"] if mode == "metric" else None, *[row[k] for k in DEPTH_KEYS]]
            for label, kind, mode, row in depth_rows(summary)]
    depth = summary["depth"]
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>DynaDepth evaluation: images</title><style>",
        "body{font-family:sans-serif;max-width:1400px;margin:auto;padding:1em}"
        "table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}"
        "th{background:#eee}img{max-width:100%}code{background:#f4f4f4}",
        "</style></head><body><h1>DynaDepth evaluation: single images</h1>",
        f"<p>{summary['frames']} image(s) from <code>{html.escape(str(summary.get('image')))}</code>; checkpoint "
        f"<code>{html.escape(str(names['model']))}</code>"
        + (f", compared with <code>{html.escape(str(names['baseline']))}</code>" if names["baseline"] else "")
        + f". Crop {html.escape(str(depth['crop']))}, {depth['min_depth_m']} &lt; gt &lt; {depth['max_depth_m']} m; "
        "scale = mean per-image median(gt)/median(pred).</p>",
        _table(["model", "ground truth", "mode", "scale", *[_LABELS[k] for k in DEPTH_KEYS]], rows),
    ]
    for name, data in figures.items():
        b64 = base64.b64encode(data).decode("ascii")
        parts.append(f"<h3>image | prediction(s) | ground truth (sparse points dilated, same colour scale) | "
                     f"error</h3><img src='data:image/png;base64,{b64}' alt='{html.escape(name)}'>")
    if summary.get("warnings"):
        parts.append("<h2>Warnings</h2><ul>" + "".join(f"<li>{html.escape(w)}</li>" for w in summary["warnings"])
                     + "</ul>")
    parts.append("</body></html>\n")
    for name, data in figures.items():
        write_bytes_atomic(out / name, data)
    write_json_atomic(out / "eval.json", summary)
    index = out / "index.html"
    write_bytes_atomic(index, "".join(parts).encode("utf-8"))
    return index
