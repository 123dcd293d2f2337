"""The report's figures (matplotlib, Agg backend, no display needed). Each returns PNG bytes.

* :func:`depth_strip` - rows of image | prediction | ground truth | error, colour bars beside;
* :func:`scale_histogram` - per-image scale ratios median(gt)/median(pred) (paper Fig. 1b), one panel
  per model (the baseline's ratios live at a different scale, e.g. ~30 for monodepth2);
* :func:`trajectory_topview` - ground truth vs fused vs pose net vs IMU positions, top view;
* :func:`translation_uncertainty` - per-axis mean |t| and variance of the translation (paper Table 5);
* :func:`training_curves` - AbsRel and mean ego-motion variance over training (paper Fig. 3).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

__all__ = ["depth_strip", "scale_histogram", "training_curves", "trajectory_topview", "translation_uncertainty"]

_DPI = 100
_SOURCE_STYLE = {
    "gt": ("ground truth", "k", "-"),
    "fused": ("fused (EKF)", "tab:blue", "-"),
    "vision": ("pose net", "tab:orange", "--"),
    "imu": ("IMU only", "tab:green", ":"),
}


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def depth_strip(samples: Sequence[Any], max_depth: float) -> bytes:
    """Depth strip of the sample frames (``SampleFrame`` with image, pred, gt); shared depth colours.

    The error panel is the absolute relative error ``|pred - gt| / gt`` (metric, unscaled) on the
    valid ground-truth pixels, clipped at 1.
    """
    rows = [s for s in samples if s.pred is not None] or list(samples)
    fig, axes = plt.subplots(len(rows), 4, figsize=(16, 2.6 * len(rows)), squeeze=False)
    for row, sample in zip(axes, rows):
        row[0].imshow(sample.image)
        row[0].set_title(f"frame {sample.index}")
        panels = [("prediction [m]", sample.pred), ("ground truth [m]", sample.gt)]
        for ax, (title, depth) in zip(row[1:3], panels):
            if depth is None:
                ax.text(0.5, 0.5, "n/a", ha="center", va="center", transform=ax.transAxes)
            else:
                shown = np.ma.masked_invalid(np.asarray(depth, dtype=np.float64))
                im = ax.imshow(shown, cmap="magma_r", vmin=0.0, vmax=max_depth)
                fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01)
            ax.set_title(title)
        ax = row[3]
        if sample.pred is not None and sample.gt is not None:
            gt = np.asarray(sample.gt, dtype=np.float64)
            with np.errstate(invalid="ignore", divide="ignore"):
                err = np.abs(np.asarray(sample.pred, dtype=np.float64) - gt) / gt
            err[~(np.isfinite(gt) & (gt > 0))] = np.nan
            im = ax.imshow(np.ma.masked_invalid(err), cmap="inferno", vmin=0.0, vmax=1.0)
            fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01)
        else:
            ax.text(0.5, 0.5, "n/a", ha="center", va="center", transform=ax.transAxes)
        ax.set_title("abs. rel. error")
        for a in row:
            a.set_xticks([])
            a.set_yticks([])
    return _png(fig)


def scale_histogram(ratios: Mapping[str, Sequence[float]]) -> bytes:
    """One histogram panel per model name -> its per-image scale ratios; a line at 1 (metric)."""
    names = [n for n, r in ratios.items() if len(r)]
    fig, axes = plt.subplots(1, max(1, len(names)), figsize=(5.5 * max(1, len(names)), 3.6), squeeze=False)
    for ax, name in zip(axes[0], names):
        values = np.asarray(ratios[name], dtype=np.float64)
        ax.hist(values, bins=min(40, max(5, len(values) // 2)), color="tab:blue", alpha=0.8)
        ax.axvline(1.0, color="k", ls="--", lw=1, label="metric (1.0)")
        ax.axvline(float(np.mean(values)), color="tab:red", lw=1.5, label=f"mean {np.mean(values):.3f}")
        ax.set_title(f"{name}: {np.mean(values):.3f} ± {np.std(values):.3f}")
        ax.set_xlabel("scale ratio median(gt) / median(pred)")
        ax.set_ylabel("images")
        ax.legend(fontsize=8)
    if not names:
        axes[0][0].text(0.5, 0.5, "no ground-truth depth", ha="center", va="center")
    return _png(fig)


def _plane_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two world axes with the largest extent (top view of a gravity-aligned drive: x and y)."""
    extent = positions.max(axis=0) - positions.min(axis=0)
    first, second = sorted(np.argsort(extent)[-2:])
    return int(first), int(second)


def trajectory_topview(positions: dict[str, np.ndarray]) -> bytes:
    """Top view of the camera positions ``{source: (P, 3)}`` (keys gt, fused, vision, imu)."""
    fig, ax = plt.subplots(figsize=(6.5, 6.0))
    gt = positions.get("gt")
    a, b = _plane_axes(gt if gt is not None else next(iter(positions.values())))
    for source, pos in positions.items():
        label, colour, style = _SOURCE_STYLE.get(source, (source, None, "-"))
        ax.plot(pos[:, a], pos[:, b], style, color=colour, label=label, lw=1.8)
        ax.plot(pos[0, a], pos[0, b], "o", color=colour, ms=4)
    ax.set_xlabel(f"world {'xyz'[a]} [m]")
    ax.set_ylabel(f"world {'xyz'[b]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("trajectory (top view, started at the ground-truth first pose)")
    return _png(fig)


def translation_uncertainty(tables: dict[str, dict[str, Any]]) -> bytes:
    """Per-axis mean |t| [m] and mean variance [m^2] bars per source (paper Table 5)."""
    names = [n for n, t in tables.items() if t]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    width = 0.8 / max(1, len(names))
    x = np.arange(3)
    for i, name in enumerate(names):
        axes[0].bar(x + i * width, tables[name]["mean_abs_t_m"], width, label=name)
        axes[1].bar(x + i * width, tables[name]["mean_var_t_m2"], width, label=name)
    for ax, title in zip(axes, ("mean |t| [m]", "mean variance of t [m²]")):
        ax.set_xticks(x + width * (len(names) - 1) / 2, ["axis-x", "axis-y", "axis-z"])
        ax.set_title(title)
        ax.legend(fontsize=8)
    if any(min(tables[n]["mean_var_t_m2"]) > 0 for n in names):
        axes[1].set_yscale("log")
    return _png(fig)


def training_curves(
    abs_rel: tuple[Sequence[float], Sequence[float]],
    variance: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    x_label: str,
) -> bytes:
    """AbsRel (left) and the mean ego-motion variance series (right) over training (paper Fig. 3)."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    xs, ys = abs_rel
    if len(ys):
        axes[0].plot(xs, ys, "-o", ms=3)
    else:
        axes[0].text(0.5, 0.5, "not logged", ha="center", va="center", transform=axes[0].transAxes)
    axes[0].set_title("validation AbsRel")
    logged = {name: series for name, series in variance.items() if len(series[1])}
    for name, (vx, vy) in logged.items():
        axes[1].plot(vx, vy, "-", label=name)
    if logged:
        axes[1].legend(fontsize=8)
        if all(min(vy) > 0 for _, vy in logged.values()):
            axes[1].set_yscale("log")
    else:
        axes[1].text(0.5, 0.5, "not logged", ha="center", va="center", transform=axes[1].transAxes)
    axes[1].set_title("mean ego-motion variance")
    for ax in axes:
        ax.set_xlabel(x_label)
        ax.grid(alpha=0.3)
    return _png(fig)
