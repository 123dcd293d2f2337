"""Depth of single images against KITTI benchmark ground truth (``dynadepth eval --image``).

Real frames come without a bag: an image (or a folder of them), the KITTI depth benchmark's 16-bit
ground-truth PNG(s) (:func:`.gt.read_depth_png`: metres x 256, 0 = none) and/or the raw Velodyne
scan(s) (``.bin``, projected with :func:`.velodyne.project_velodyne`), and the recording day's
calibration. Each image goes through **the node's estimator** (:class:`~dynadepth_core.estimator.
Estimator`, reset before every image, so every image is a first frame: depth net only) with the
intrinsics of ``P_rect_0X`` scaled from ``S_rect_0X`` to the image (the estimator scales them on to
the network input), and is scored with the KITTI/Eigen protocol of :mod:`.metrics` (Garg crop,
1e-3 < gt < 80 m, median-scaled and metric, scale ratio ``median(gt)/median(pred)``).

Folders are matched by file stem: ``IMAGES/0000000005.png`` with ``GT/0000000005.png`` and
``SCANS/0000000005.bin`` (KITTI's own layout: ``image_02/data``, ``proj_depth/groundtruth/image_02``,
``velodyne_points/data``). A second checkpoint (``baseline_checkpoint``: the vision-only baseline or
the previous shipped model) is scored on the same images through the same path, side by side.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.gt import read_depth_png
from dynadepth_core.evaluation.metrics import DEFAULT_MAX_DEPTH_M, DEFAULT_MIN_DEPTH_M, DEPTH_KEYS, DepthAccumulator
from dynadepth_core.evaluation.velodyne import project_velodyne, read_velodyne_bin
from dynadepth_core.geometry.undistort import scale_intrinsic_rows

__all__ = [
    "GT_KINDS",
    "FrameFiles",
    "ImageEvalOptions",
    "ImageEvalRun",
    "ImageSample",
    "SingleImageDepth",
    "kitti_camera",
    "pair_frames",
    "read_rgb",
    "run_image_evaluation",
    "summarize_images",
]

GT_KINDS = ("png", "velodyne")
"""Ground-truth kinds of an image: the benchmark's PNG and the projected raw scan."""

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp")
_ASPECT_TOLERANCE = 0.01
_LOG = logging.getLogger("dynadepth.eval")


@dataclass(frozen=True)
class FrameFiles:
    """One image and the ground truth found for it (either may be None, not both)."""

    name: str
    image: Path
    gt_png: Path | None = None
    velodyne: Path | None = None


def _listing(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in suffixes}


def _check_exists(path: Path | None, flag: str) -> None:
    if path is not None and not path.exists():
        raise EvaluationError(f"{flag} {path} does not exist: check the path")


def pair_frames(image: Path, gt_png: Path | None = None, velodyne: Path | None = None) -> tuple[list[FrameFiles], int]:
    """Match images with ground truth: one file with files, or folders by file stem.

    Returns ``(frames, skipped)``: frames with at least one ground truth, and the number of images
    of a folder that had none (left out).
    """
    for path, flag in ((image, "--image"), (gt_png, "--gt-png"), (velodyne, "--velodyne")):
        _check_exists(path, flag)
    if gt_png is None and velodyne is None:
        raise EvaluationError("--image needs ground truth: pass --gt-png (KITTI 16-bit PNG) and/or --velodyne (.bin)")
    if image.is_file():
        for path, flag in ((gt_png, "--gt-png"), (velodyne, "--velodyne")):
            if path is not None and path.is_dir():
                raise EvaluationError(f"--image is one file but {flag} {path} is a folder: give one file for each")
        return [FrameFiles(image.stem, image, gt_png, velodyne)], 0
    for path, flag in ((gt_png, "--gt-png"), (velodyne, "--velodyne")):
        if path is not None and not path.is_dir():
            raise EvaluationError(f"--image is a folder but {flag} {path} is a file: give a folder (matched by name)")
    images = _listing(image, _IMAGE_SUFFIXES)
    if not images:
        raise EvaluationError(f"--image folder {image} has no images ({', '.join(_IMAGE_SUFFIXES)})")
    pngs = _listing(gt_png, (".png",)) if gt_png is not None else {}
    scans = _listing(velodyne, (".bin",)) if velodyne is not None else {}
    frames = [FrameFiles(stem, path, pngs.get(stem), scans.get(stem)) for stem, path in images.items()]
    kept = [f for f in frames if f.gt_png is not None or f.velodyne is not None]
    if not kept:
        raise EvaluationError(
            f"no image in {image} has ground truth of the same name in {gt_png or velodyne} "
            f"(e.g. {next(iter(images))}.png): folders are matched by file stem"
        )
    return kept, len(frames) - len(kept)


def read_rgb(path: Path) -> np.ndarray:
    """An image file -> (H, W, 3) uint8 RGB (grey images replicated to three channels)."""
    import cv2

    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise EvaluationError(f"cannot read image {path}: not an image file")
    if raw.dtype != np.uint8:
        raise EvaluationError(f"image {path} is {raw.dtype}: need an 8-bit image (is it a depth PNG?)")
    if raw.ndim == 2:
        return np.ascontiguousarray(np.repeat(raw[:, :, None], 3, axis=2))
    if raw.shape[2] == 4:
        raw = raw[:, :, :3]
    return np.ascontiguousarray(raw[:, :, ::-1])


def kitti_camera(calib: Path, camera: str, height: int, width: int) -> tuple[np.ndarray, np.ndarray | None]:
    """``(K (3, 3), T_cam_velo (4, 4) or None)`` of KITTI camera ``camera`` for an image of (height, width).

    ``calib``: the recording day's folder (``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt``,
    ``calib_imu_to_velo.txt``) or its ``calib_cam_to_cam.txt``. K is ``P_rect_0X[:, :3]`` scaled from
    ``S_rect_0X`` to the image with pixel centres mapped as ``cv2.resize`` maps them (``c' = (c + 0.5) s - 0.5``); an
    image of another aspect ratio (a crop) is refused. ``T_cam_velo`` maps lidar points into the
    rectified camera (``R_rect_00`` and the ``P_rect`` offset included): None when the velodyne
    calibration is missing.
    """
    from dynadepth_core.data.kitti.calib import load_calib, read_calib_file
    from dynadepth_core.data.kitti.errors import KittiError

    folder = calib.parent if calib.is_file() else calib
    cam = read_calib_file(folder / "calib_cam_to_cam.txt")
    p_rect = cam.get(f"P_rect_{camera}")
    if p_rect is None or p_rect.size != 12:
        raise EvaluationError(f"{folder / 'calib_cam_to_cam.txt'} has no P_rect_{camera}: choose --camera 00..03")
    size = cam.get(f"S_rect_{camera}")
    src_w, src_h = (float(size[0]), float(size[1])) if size is not None and size.size == 2 else (1242.0, 375.0)
    sx, sy = width / src_w, height / src_h
    if abs(sx - sy) > _ASPECT_TOLERANCE * max(sx, sy):
        raise EvaluationError(
            f"image {width}x{height} has another aspect ratio than S_rect_{camera} {src_w:.0f}x{src_h:.0f} "
            "(a crop?): scaling K would be wrong; pass --intrinsics FX FY CX CY of the image"
        )
    K = scale_intrinsic_rows(p_rect.reshape(3, 4)[:, :3], sx, sy)  # pixel centres, as cv2.resize
    try:
        kc = load_calib(folder)
    except KittiError:
        return K, None
    T_cam_imu = kc.camera(camera).T_cam_imu
    return K, T_cam_imu @ np.linalg.inv(kc.T_velo_imu)


def intrinsics_matrix(values: tuple[float, float, float, float]) -> np.ndarray:
    """``(fx, fy, cx, cy)`` [px] -> K (3, 3)."""
    fx, fy, cx, cy = (float(v) for v in values)
    if fx <= 0 or fy <= 0:
        raise EvaluationError(f"--intrinsics: focal lengths must be positive, got fx={fx} fy={fy}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


class SingleImageDepth:
    """The node's estimator used on independent images: reset, one first frame, its depth.

    ``depth(rgb (H, W, 3) uint8, K (3, 3))`` -> (H, W) float32 metres (the estimator's output at
    the image resolution).
    """

    def __init__(self, checkpoint: str | None, device: str = "auto", options: dict[str, Any] | None = None) -> None:
        from dynadepth_core.estimator import Estimator, EstimatorConfig

        values: dict[str, Any] = {"checkpoint": checkpoint, "device": device}
        values.update(options or {})
        self.estimator = Estimator(EstimatorConfig(**values))
        self.checkpoint = str(self.estimator.meta.get("checkpoint", checkpoint))
        self._stamp_ns = 0

    @property
    def inference_info(self) -> dict[str, Any]:
        """Device, precision, backend and input size in use."""
        return dict(self.estimator.inference_info)

    def depth(self, rgb: np.ndarray, K: np.ndarray) -> np.ndarray:
        self.estimator.reset("independent image")
        self._stamp_ns += 100_000_000_000  # 100 s apart: never paired with the previous image
        results = list(self.estimator.feed_image(self._stamp_ns, rgb, K)) + list(self.estimator.flush())
        if not results:
            raise EvaluationError("the estimator returned no depth for an image (internal error: report it)")
        depth = np.asarray(results[-1].depth, dtype=np.float32)
        if depth.shape != rgb.shape[:2]:
            import cv2

            depth = np.asarray(cv2.resize(depth, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR),
                               dtype=np.float32)
        return depth


@dataclass
class ImageEvalOptions:
    """What ``dynadepth eval --image`` evaluates (CLI options map 1:1)."""

    image: Path
    gt_png: Path | None = None
    velodyne: Path | None = None
    calib: Path | None = None
    intrinsics: tuple[float, float, float, float] | None = None
    camera: str = "02"
    checkpoint: str | None = None
    baseline_checkpoint: str | None = None
    crop: str = "garg"
    min_depth: float = DEFAULT_MIN_DEPTH_M
    max_depth: float = DEFAULT_MAX_DEPTH_M
    device: str = "auto"
    max_frames: int | None = None
    report_samples: int = 4
    estimator_options: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Raise :class:`EvaluationError` for a bad option value (naming the option)."""
        if self.calib is None and self.intrinsics is None:
            raise EvaluationError("--image needs the camera: pass --calib (KITTI calib folder) or --intrinsics")
        if self.calib is None and self.velodyne is not None:
            raise EvaluationError("--velodyne needs --calib (the lidar-to-camera calibration)")
        if self.crop not in ("garg", "none"):
            raise EvaluationError(f"--crop {self.crop!r}: use garg or none")
        if not 0 <= self.min_depth < self.max_depth:
            raise EvaluationError(f"--max-depth {self.max_depth} must be above the minimum depth {self.min_depth}")
        if self.max_frames is not None and self.max_frames < 1:
            raise EvaluationError(f"--max-frames {self.max_frames}: need at least 1 image")


@dataclass
class ImageSample:
    """One image kept for the report: the input, the predictions and the ground truths."""

    name: str
    image: np.ndarray  # (H, W, 3) uint8
    pred: np.ndarray  # (H, W) metres
    gt: dict[str, np.ndarray] = field(default_factory=dict)  # kind -> (H, W) metres, NaN invalid
    baseline: np.ndarray | None = None

    @property
    def index(self) -> str:
        return self.name


@dataclass
class ImageEvalRun:
    """Per ground-truth kind accumulators of both models, per-image rows, report samples."""

    options: ImageEvalOptions
    frames: int = 0
    skipped_images: int = 0
    depth: dict[str, DepthAccumulator] = field(default_factory=dict)
    baseline_depth: dict[str, DepthAccumulator] = field(default_factory=dict)
    per_image: list[dict[str, Any]] = field(default_factory=list)
    samples: list[ImageSample] = field(default_factory=list)
    checkpoint: str = ""
    baseline_checkpoint: str | None = None
    inference: dict[str, Any] = field(default_factory=dict)
    K_first: list[list[float]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def warn(self, text: str) -> None:
        """Record a warning (kept in the JSON, and logged to stderr)."""
        self.warnings.append(text)
        _LOG.warning(text)


def _ground_truths(frame: FrameFiles, shape: tuple[int, int], T_cam_velo: np.ndarray | None,
                   K: np.ndarray) -> dict[str, np.ndarray]:
    gts: dict[str, np.ndarray] = {}
    if frame.gt_png is not None:
        gt = read_depth_png(frame.gt_png)
        if gt.shape != shape:
            raise EvaluationError(
                f"ground truth {frame.gt_png} is {gt.shape[1]}x{gt.shape[0]} but image {frame.image} is "
                f"{shape[1]}x{shape[0]}: they must be the same frame at the same resolution"
            )
        gts["png"] = gt
    if frame.velodyne is not None:
        if T_cam_velo is None:
            raise EvaluationError(
                "--velodyne needs calib_velo_to_cam.txt and calib_imu_to_velo.txt in the --calib folder"
            )
        gts["velodyne"] = project_velodyne(read_velodyne_bin(frame.velodyne), T_cam_velo, K, *shape)
    return gts


def _row(name: str, kind: str, model: str, acc: DepthAccumulator) -> dict[str, Any]:
    scaled, metric = acc.median_scaled[-1], acc.metric[-1]
    return {"image": name, "gt": kind, "model": model, "valid_pixels": int(metric["valid_pixels"]),
            "scale_ratio": metric["scale_ratio"], "median_scaled_abs_rel": scaled["abs_rel"],
            "metric_abs_rel": metric["abs_rel"], "metric_a1": metric["a1"]}


def _score(run: ImageEvalRun, accs: dict[str, DepthAccumulator], name: str, model: str,
           pred: np.ndarray, gts: dict[str, np.ndarray]) -> None:
    opts = run.options
    for kind, gt in gts.items():
        acc = accs.setdefault(kind, DepthAccumulator(opts.min_depth, opts.max_depth, opts.crop))
        if acc.add(pred, gt) is None:
            run.warn(f"{name}: no valid {kind} ground-truth pixel inside the crop and depth range: not scored")
            continue
        run.per_image.append(_row(name, kind, model, acc))


def run_image_evaluation(options: ImageEvalOptions) -> ImageEvalRun:
    """Predict and score every matched image; returns the collected :class:`ImageEvalRun`."""
    options.validate()
    frames, skipped = pair_frames(options.image, options.gt_png, options.velodyne)
    if options.max_frames is not None:
        frames = frames[: options.max_frames]
    run = ImageEvalRun(options=options, skipped_images=skipped)
    if skipped:
        run.warn(f"{skipped} image(s) in {options.image} have no ground truth of the same name: left out")
    model = SingleImageDepth(options.checkpoint, options.device, options.estimator_options)
    run.checkpoint, run.inference = model.checkpoint, model.inference_info
    baseline = None
    if options.baseline_checkpoint:
        baseline = SingleImageDepth(options.baseline_checkpoint, options.device, options.estimator_options)
        run.baseline_checkpoint = baseline.checkpoint
    keep = {round(float(i)) for i in np.linspace(0, len(frames) - 1, min(options.report_samples, len(frames)))}
    for index, frame in enumerate(frames):
        rgb = read_rgb(frame.image)
        shape = (int(rgb.shape[0]), int(rgb.shape[1]))
        if options.intrinsics is not None:
            K, T_cam_velo = intrinsics_matrix(options.intrinsics), None
            if options.calib is not None:
                T_cam_velo = kitti_camera(options.calib, options.camera, *shape)[1]
        else:
            assert options.calib is not None
            K, T_cam_velo = kitti_camera(options.calib, options.camera, *shape)
        if not run.K_first:
            run.K_first = K.tolist()
        gts = _ground_truths(frame, shape, T_cam_velo, K)
        pred = model.depth(rgb, K)
        _score(run, run.depth, frame.name, "model", pred, gts)
        base = None
        if baseline is not None:
            base = baseline.depth(rgb, K)
            _score(run, run.baseline_depth, frame.name, "baseline", base, gts)
        if index in keep:
            run.samples.append(ImageSample(frame.name, rgb, pred, gts, base))
        run.frames += 1
    return run


def _depth_blocks(accs: dict[str, DepthAccumulator]) -> dict[str, Any]:
    by_gt = {kind: {**acc.summary(), "gt_kind": kind} for kind, acc in accs.items() if acc.count}
    if not by_gt:
        raise EvaluationError("no image had valid ground-truth depth: check --max-depth, --crop and the gt files")
    primary = next(kind for kind in GT_KINDS if kind in by_gt)
    return {"depth": by_gt[primary], "depth_by_gt": by_gt}


def summarize_images(run: ImageEvalRun) -> dict[str, Any]:
    """The eval JSON of an image run (same ``frames``/``depth``/``ego_motion`` keys as a bag run).

    ``depth`` is scored against the PNG when given (else the projected scan), ``depth_by_gt`` has
    both; ``ego_motion`` is null for every source (independent images have no motion).
    """
    opts = run.options
    note = "independent images: no ego-motion"
    out: dict[str, Any] = {
        "mode": "images",
        "frames": run.frames,
        "image": str(opts.image),
        "gt_png": None if opts.gt_png is None else str(opts.gt_png),
        "velodyne": None if opts.velodyne is None else str(opts.velodyne),
        "calib": None if opts.calib is None else str(opts.calib),
        "camera": opts.camera,
        "K_image": run.K_first,
        "checkpoint": run.checkpoint,
        **_depth_blocks(run.depth),
        "ego_motion": {s: {"rpe_trans_m": None, "rpe_rot_deg": None, "ate_m": None, "nees": None, "note": note}
                       for s in ("fused", "vision", "imu")},
        "per_image": run.per_image,
        "skipped_images": run.skipped_images,
        "inference": run.inference,
        "warnings": run.warnings,
    }
    if run.baseline_checkpoint is not None and run.baseline_depth:
        out["baseline"] = {"checkpoint": run.baseline_checkpoint, **_depth_blocks(run.baseline_depth)}
    return out


def depth_rows(summary: dict[str, Any]) -> list[tuple[str, str, str, dict[str, Any]]]:
    """``(model, gt kind, mode, row)`` of the summary's models x ground truths x modes (for tables)."""
    models = [("model", summary)] + ([("baseline", summary["baseline"])] if "baseline" in summary else [])
    rows = []
    for label, block in models:
        for kind, depth in block["depth_by_gt"].items():
            for mode in ("median_scaled", "metric"):
                rows.append((label, kind, mode, {**{k: depth[mode][k] for k in DEPTH_KEYS},
                                                 "scale_ratio": depth["scale_ratio"]}))
    return rows
