"""The report's figures (matplotlib, Agg backend, no display needed). Each returns PNG bytes.

* :func:`depth_strip` - rows of image | prediction | ground truth | error, colour bars beside;
* :func:`scale_histogram` - per-image scale ratios median(gt)/median(pred) (paper Fig. 1b), one panel
  per model (the baseline's ratios live at a different scale, e.g. ~30 for monodepth2);
* :func:`trajectory_topview` - ground truth vs fused vs pose net vs IMU positions, top view;
* :func:`translation_uncertainty` - per-axis mean |t| and variance of the translation (paper Table 5);
* :func:`training_curves` - AbsRel and mean ego-motion variance over training (paper Fig. 3);
* :func:`panel_grid` - rows of image / depth / error panels (the real-image figure, :mod:`.real_report`).

Depth is drawn with one colour map (:data:`DEPTH_CMAP`, near = light, far = purple, never black)
on a dark background, with the same scale for prediction and ground truth in a row. Sparse ground
truth (lidar, the KITTI benchmark PNG) is drawn dilated (:func:`display_depth`: each empty pixel
next to a point takes the nearest depth of its k x k neighbourhood) so single points stay visible;
the metrics always use the undilated ground truth.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap

__all__ = [
    "DEPTH_CMAP",
    "Panel",
    "depth_strip",
    "depth_vmax",
    "display_depth",
    "panel_grid",
    "scale_histogram",
    "shown_scaled",
    "training_curves",
    "trajectory_topview",
    "translation_uncertainty",
]

_BACKGROUND = "#161616"
DEPTH_CMAP = ListedColormap(plt.get_cmap("magma_r")(np.linspace(0.0, 0.82, 256)), name="depth").with_extremes(
    bad=_BACKGROUND
)
"""magma_r without its black end (far stays visible on the dark background); NaN = background."""
SPARSE_SHARE = 0.5
"""A ground truth with fewer valid pixels than this share is sparse and drawn dilated."""

_DPI = 100
_SOURCE_STYLE = {
    "gt": ("ground truth", "k", "-"),
    "fused": ("fused (EKF)", "tab:blue", "-"),
    "vision": ("visual measurement", "tab:orange", "--"),
    "pose_net": ("pose net", "tab:red", "-."),
    "imu": ("IMU only", "tab:green", ":"),
}


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def display_depth(depth: Any, dilate: int | None = None, allow_zero: bool = False) -> np.ma.MaskedArray:
    """Depth (H, W) metres, NaN/<= 0 invalid, as a masked array for ``imshow``; sparse maps dilated.

    ``dilate``: neighbourhood size k (odd); ``None`` = automatic: 0 for a dense map (share of valid
    pixels >= :data:`SPARSE_SHARE`), else 3 below 600 px width and 5 above. Measured points keep
    their value; an empty pixel takes the **nearest** depth of its k x k neighbourhood (a min filter,
    as a nearer surface hides a farther one). ``allow_zero``: 0 is a value (error maps), not "none".
    """
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & ((d >= 0) if allow_zero else (d > 0))
    if dilate is None:
        dilate = 0 if valid.mean() >= SPARSE_SHARE else (3 if d.shape[-1] < 600 else 5)
    if dilate > 1 and valid.any():
        import cv2

        filled = np.where(valid, d, np.inf).astype(np.float32)
        near = cv2.erode(filled, np.ones((dilate, dilate), np.uint8), borderType=cv2.BORDER_CONSTANT,
                         borderValue=float("inf"))
        d = np.where(valid, d, near)
        valid = np.isfinite(d)
    return np.ma.masked_array(np.where(valid, d, 0.0), mask=~valid)


def depth_vmax(*depths: Any, max_depth: float = 80.0) -> float:
    """A shared colour-scale top [m]: the 95th percentile of the valid depths rounded up to 5 m, <= max_depth."""
    values = [np.asarray(d, dtype=np.float64).ravel() for d in depths if d is not None]
    flat = np.concatenate(values) if values else np.zeros(0)
    flat = flat[np.isfinite(flat) & (flat > 0)]
    if not len(flat):
        return float(max_depth)
    return float(min(max_depth, max(5.0, np.ceil(np.percentile(flat, 95) / 5.0) * 5.0)))


def _depth_panel(fig: Any, ax: Any, depth: Any, vmax: float, dilate: int | None = None) -> None:
    ax.set_facecolor(_BACKGROUND)
    im = ax.imshow(display_depth(depth, dilate), cmap=DEPTH_CMAP, vmin=0.0, vmax=vmax, interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01)


@dataclass
class Panel:
    """One panel of :func:`panel_grid`: ``kind`` image (H, W, 3) uint8, depth (H, W) m, error (H, W) 0-1, or text."""

    title: str
    kind: str
    data: Any = None
    vmax: float | None = None  # depth colour-scale top [m]; None = shared over the row's depth panels


def panel_grid(rows: Sequence[Sequence[Panel]], max_depth: float = 80.0, panel_width: float = 4.2) -> bytes:
    """Rows of panels; the depth panels of one row share one colour scale (:func:`depth_vmax`)."""
    ncols = max(len(r) for r in rows)

    def row_aspect(panels: Sequence[Panel]) -> float:
        shapes = [np.asarray(p.data).shape for p in panels if p.kind != "text" and p.data is not None]
        return max((sh[0] / sh[1] for sh in shapes), default=0.3)

    heights = [panel_width * row_aspect(r) + 0.6 for r in rows]
    fig, axes = plt.subplots(len(rows), ncols, figsize=(panel_width * ncols, sum(heights)), squeeze=False,
                             gridspec_kw={"height_ratios": heights})
    for row, panels in zip(axes, rows):
        vmax = depth_vmax(*[p.data for p in panels if p.kind == "depth"], max_depth=max_depth)
        for ax, panel in zip(row, panels):
            if panel.data is None or panel.kind == "text":
                ax.text(0.5, 0.5, "n/a" if panel.data is None else str(panel.data), ha="center", va="center",
                        transform=ax.transAxes, fontsize=9, wrap=True)
            elif panel.kind == "image":
                ax.imshow(panel.data)
            elif panel.kind == "depth":
                _depth_panel(fig, ax, panel.data, vmax if panel.vmax is None else panel.vmax)
            elif panel.kind == "error":
                ax.set_facecolor(_BACKGROUND)
                im = ax.imshow(display_depth(panel.data, allow_zero=True), cmap="inferno", vmin=0.0, vmax=1.0,
                               interpolation="nearest")
                fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01)
            else:
                raise ValueError(f"unknown panel kind {panel.kind!r}")
            ax.set_title(panel.title, fontsize=9)
        for ax in row[len(panels):]:
            ax.axis("off")
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    return _png(fig)


def shown_scaled(pred: Any, gt: Any | None) -> tuple[Any, str]:
    """``(depth to draw, title note)``: a prediction far from metric (median(gt)/median(pred) outside
    0.5-2, e.g. a vision-only model) is drawn median-scaled to the ground truth, so that it is visible
    on the shared colour scale; the note says so. Metrics never use this."""
    if gt is None:
        return pred, ""
    g, p = np.asarray(gt, dtype=np.float64), np.asarray(pred, dtype=np.float64)
    valid = np.isfinite(g) & (g > 0) & np.isfinite(p) & (p > 0)
    if not valid.any():
        return pred, ""
    ratio = float(np.median(g[valid]) / np.median(p[valid]))
    if 0.5 <= ratio <= 2.0:
        return pred, ""
    return p * ratio, f" (drawn x{ratio:.1f}: median-scaled)"


def abs_rel_error(pred: Any, gt: Any) -> np.ndarray:
    """|pred - gt| / gt (H, W) on the valid ground-truth pixels, NaN elsewhere (for an error panel)."""
    g = np.asarray(gt, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.abs(np.asarray(pred, dtype=np.float64) - g) / g
    err[~(np.isfinite(g) & (g > 0))] = np.nan
    return np.clip(err, 0.0, 1.0)


def depth_strip(samples: Sequence[Any], max_depth: float) -> bytes:
    """Depth strip of the sample frames (``SampleFrame`` with image, pred, gt); shared depth colours.

    image | prediction | ground truth (dilated when sparse) | absolute relative error ``|pred - gt| / gt``
    (metric, unscaled) on the valid ground-truth pixels, clipped at 1.
    """
    rows = [s for s in samples if s.pred is not None] or list(samples)
    grid = []
    for sample in rows:
        err = None if sample.pred is None or sample.gt is None else abs_rel_error(sample.pred, sample.gt)
        grid.append([Panel(f"frame {sample.index}", "image", sample.image),
                     Panel("prediction [m]", "depth", sample.pred),
                     Panel("ground truth [m]", "depth", sample.gt),
                     Panel("abs. rel. error", "error", err)])
    return panel_grid(grid, max_depth)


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


def online_scale(ratios: Sequence[float], scales: Sequence[float]) -> bytes:
    """``online_scale`` over the drive: per scored image the net's own scale against ground truth
    (``median(gt) / median(net)`` = the published image's ratio times the scale applied to it), the scale
    the estimator applied (measured from the IMU / GNSS, never from ground truth) and the published
    image's ratio; 1 = metric."""
    r = np.asarray(ratios, dtype=np.float64)
    s = np.asarray(scales, dtype=np.float64)
    n = min(len(r), len(s))
    r, s = r[:n], s[:n]
    fig, ax = plt.subplots(figsize=(8, 3.4))
    k = np.arange(n)
    ax.plot(k, r * s, color="tab:gray", lw=1.2, label="the net's scale: median(gt) / median(net)")
    ax.plot(k, s, color="tab:blue", lw=2, label="online_scale applied (from the sensors)")
    ax.plot(k, r, color="tab:red", lw=1.2, label="published: median(gt) / median(published)")
    ax.axhline(1.0, color="k", ls="--", lw=1)
    ax.set_xlabel("image (scored, in order)")
    ax.set_ylabel("scale")
    ax.set_title(f"published scale {np.mean(r):.3f} ± {np.std(r):.3f}, the net's {np.mean(r * s):.3f} ± "
                 f"{np.std(r * s):.3f}" if n else "no ground-truth depth")
    ax.legend(fontsize=8)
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
