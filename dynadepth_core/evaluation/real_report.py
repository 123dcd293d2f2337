"""The real-images figure: the shipped model (and optionally a second one) on real KITTI and EuRoC frames.

    python -m dynadepth_core.evaluation.real_report --out docs/real_images.png \\
        [--data ../shared/data/real] [--checkpoint CKPT] [--compare-checkpoint CKPT] [--json OUT.json]

Rows: the KITTI frame (``kitti_frame_fullres``: image | prediction(s), then the benchmark's
ground-truth PNG | the projected raw Velodyne scan | the metric error; sparse points dilated on a
dark background, one colour scale per frame) and a few EuRoC ``cam0`` frames (``euroc_10frames``:
grey 752x480 replicated to three channels, undistorted with ``cv2.undistort`` and the radtan
coefficients of ``sensor.yaml`` to a pinhole image with the same K, unless ``--raw-euroc``;
no ground truth, depth only). The KITTI numbers (:mod:`.image_eval`, Garg crop, 80 m) are printed,
written to ``--json`` and put in the row titles. Real images are for evaluation only (never training).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.evaluation import plots
from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.image_eval import (
    ImageEvalOptions,
    SingleImageDepth,
    read_rgb,
    run_image_evaluation,
    summarize_images,
)

__all__ = ["euroc_camera", "main", "real_images_figure"]

_KITTI = "kitti_frame_fullres"
_EUROC = "euroc_10frames"
_DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"


def euroc_camera(sensor_yaml: Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """``(K (3, 3), D (4,) radtan k1 k2 p1 p2, (width, height))`` of an ASL/EuRoC ``sensor.yaml``."""
    from dynadepth_core.files import read_yaml_mapping

    data = read_yaml_mapping(sensor_yaml, "EuRoC camera file", EvaluationError, "intrinsics and distortion")
    try:
        fu, fv, cu, cv = (float(v) for v in data["intrinsics"])
        dist = np.asarray([float(v) for v in data.get("distortion_coefficients", [0, 0, 0, 0])], dtype=np.float64)
        width, height = (int(v) for v in data["resolution"])
    except (KeyError, TypeError, ValueError) as err:
        raise EvaluationError(f"{sensor_yaml}: need intrinsics [fu, fv, cu, cv] and resolution [w, h] ({err})") from err
    model = str(data.get("distortion_model", "radial-tangential"))
    if model not in ("radial-tangential", "radtan", "plumb_bob"):
        raise EvaluationError(f"{sensor_yaml}: distortion model {model!r} is not radial-tangential (use --raw-euroc)")
    K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
    return K, dist, (width, height)


def _euroc_images(root: Path, count: int, undistort: bool) -> list[tuple[str, np.ndarray, np.ndarray]]:
    import cv2

    cam = root / "cam0"
    K, dist, _ = euroc_camera(cam / "sensor.yaml")
    files = sorted((cam / "data").glob("*.png"))
    if not files:
        raise EvaluationError(f"no images in {cam / 'data'}")
    picks = [files[round(float(i))] for i in np.linspace(0, len(files) - 1, min(count, len(files)))]
    out = []
    for path in picks:
        rgb = read_rgb(path)
        if undistort:
            rgb = cv2.undistort(rgb, K, dist, None, K)  # pinhole image with the same K
        out.append((f"EuRoC cam0 {path.stem}" + ("" if undistort else " (raw, distorted)"), rgb, K))
    return out


def _titles(summary: dict[str, Any]) -> tuple[str, str | None]:
    def line(block: dict[str, Any]) -> str:
        d = block["depth_by_gt"].get("png") or block["depth"]
        return (f"AbsRel {d['median_scaled']['abs_rel']:.3f} median-scaled\n{d['metric']['abs_rel']:.3f} metric, "
                f"scale {d['scale_ratio']['mean']:.2f} (vs PNG)")

    return line(summary), (line(summary["baseline"]) if "baseline" in summary else None)


def real_images_figure(
    data: Path,
    checkpoint: str | None = None,
    compare_checkpoint: str | None = None,
    names: tuple[str, str] = ("model", "compare"),
    euroc_frames: int = 2,
    undistort: bool = True,
    device: str = "auto",
    estimator_options: dict[str, Any] | None = None,
) -> tuple[bytes, dict[str, Any]]:
    """The figure (PNG bytes) and the KITTI frame's eval summary (``summarize_images``)."""
    kitti = data / _KITTI
    if not kitti.is_dir():
        raise EvaluationError(f"no {kitti}: pass --data (the shared real-data folder, see its README)")
    options = ImageEvalOptions(
        image=kitti / "sync_rect" / "cam_02.png", gt_png=kitti / "depth_completion" / "groundtruth_image_02.png",
        velodyne=kitti / "lidar_data.bin", calib=kitti, checkpoint=checkpoint,
        baseline_checkpoint=compare_checkpoint, device=device, estimator_options=dict(estimator_options or {}),
    )
    run = run_image_evaluation(options)
    summary = summarize_images(run)
    title, title_cmp = _titles(summary)
    sample = run.samples[0]
    vmax = plots.depth_vmax(sample.pred, *sample.gt.values())
    top = [plots.Panel("KITTI 2011_09_26 drive 0001, frame 5, cam 02", "image", sample.image),
           plots.Panel(f"{names[0]}: {title}", "depth", sample.pred, vmax)]
    if sample.baseline is not None:
        shown, note = plots.shown_scaled(sample.baseline, sample.gt["png"])
        top.append(plots.Panel(f"{names[1]}{note}: {title_cmp}", "depth", shown, vmax))
    gt = sample.gt["png"]
    rows = [top, [plots.Panel("ground truth: KITTI benchmark PNG (points dilated)", "depth", gt, vmax),
                  plots.Panel("ground truth: raw Velodyne scan projected (dilated)", "depth",
                              sample.gt["velodyne"], vmax),
                  plots.Panel(f"{names[0]}: abs. rel. error vs PNG (metric)", "error",
                              plots.abs_rel_error(sample.pred, gt))]]
    euroc = data / _EUROC
    euroc = euroc / "mav0" if (euroc / "mav0").is_dir() else euroc  # the ASL layout or its mav0 folder
    if euroc_frames > 0 and (euroc / "cam0").is_dir():
        models = [SingleImageDepth(checkpoint, device, estimator_options)]
        if compare_checkpoint:
            models.append(SingleImageDepth(compare_checkpoint, device, estimator_options))
        for label, rgb, K in _euroc_images(euroc, euroc_frames, undistort):
            preds = [m.depth(rgb, K) for m in models]
            notes = [""] * len(preds)
            if len(preds) == 2:  # an up-to-scale model is drawn scaled to the first one's median
                preds[1], notes[1] = plots.shown_scaled(preds[1], preds[0])
            top_m = plots.depth_vmax(*preds, max_depth=80.0)
            rows.append([plots.Panel(label, "image", rgb)]
                        + [plots.Panel(f"{n}{note} [m]\n(no ground truth)", "depth", p, top_m)
                           for n, p, note in zip(names, preds, notes)])
    return plots.panel_grid(rows, panel_width=4.6), summary


def main(argv: list[str] | None = None) -> int:
    """``python -m dynadepth_core.evaluation.real_report``: write the figure (and the KITTI JSON)."""
    from dynadepth_core.files import write_bytes_atomic, write_json_atomic

    parser = argparse.ArgumentParser(prog="python -m dynadepth_core.evaluation.real_report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="PNG to write, e.g. docs/real_images.png")
    parser.add_argument("--data", default=str(_DEFAULT_DATA), help=f"real-data folder (default {_DEFAULT_DATA})")
    parser.add_argument("--checkpoint", default=None, help="model (default: the shipped one)")
    parser.add_argument("--compare-checkpoint", default=None, help="a second model shown beside it")
    parser.add_argument("--names", nargs=2, default=("model", "compare"), metavar=("NAME", "COMPARE"),
                        help="panel labels of the two models (default: model compare)")
    parser.add_argument("--euroc-frames", type=int, default=2, help="EuRoC frames shown (default 2; 0 = none)")
    parser.add_argument("--raw-euroc", action="store_true", help="show the EuRoC images distorted, as recorded")
    parser.add_argument("--json", default=None, help="also write the KITTI frame's eval JSON here")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--backend", default=None, choices=["auto", "eager", "compile", "jit", "onnxruntime"])
    parser.add_argument("--precision", default=None, choices=["auto", "fp32", "bf16", "fp16"])
    args = parser.parse_args(argv)
    estimator = {k: getattr(args, k) for k in ("backend", "precision") if getattr(args, k)}
    try:
        png, summary = real_images_figure(Path(args.data), args.checkpoint, args.compare_checkpoint,
                                          tuple(args.names), args.euroc_frames, not args.raw_euroc, args.device,
                                          estimator)
    except EvaluationError as err:
        print(f"real_report: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {write_bytes_atomic(args.out, png)}", file=sys.stderr)
    if args.json:
        print(f"wrote {write_json_atomic(args.json, summary)}", file=sys.stderr)
    for label, block in (("model", summary), ("compare", summary.get("baseline"))):
        if block:
            for kind, d in block["depth_by_gt"].items():
                print(f"{label:<8} {kind:<9} median-scaled AbsRel {d['median_scaled']['abs_rel']:.3f}  metric AbsRel "
                      f"{d['metric']['abs_rel']:.3f}  scale {d['scale_ratio']['mean']:.3f}  ({block['checkpoint']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
