"""``dynadepth eval``: depth, scale and ego-motion (with covariance) of the node's estimator on a bag.

Runs the very estimator the node runs (:class:`dynadepth_core.estimator.Estimator`) over the bag
and scores it against the bag's ground truth (docs/EVALUATION.md):

    dynadepth eval --bag bags/synth_val --json out/eval.json --report out/report
    dynadepth eval --checkpoint runs/x/best.pt --bag BAG --degrade illumination --max-frames 200

or over single real images against KITTI depth-benchmark ground truth (:mod:`..evaluation.image_eval`):

    dynadepth eval --image IMG.png|DIR --gt-png GT.png|DIR [--velodyne SCAN.bin|DIR] --calib KITTI_DAY_DIR
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from dynadepth_core.data.schema import DEFAULT_TOPICS
from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.metrics import DEPTH_KEYS

_TOPIC_OPTIONS = {"image_topic": "image", "camera_info_topic": "camera_info", "imu_topic": "imu",
                  "odom_topic": "gt_odom"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of `dynadepth eval`."""
    parser.add_argument("--bag", default=None, help="bag to evaluate (rosbag2 directory, .mcap/.db3, or ROS 1 .bag)")
    images = parser.add_argument_group(
        "single images (instead of --bag): KITTI depth-benchmark ground truth, folders matched by file name")
    images.add_argument("--image", default=None, metavar="IMG|DIR", help="an image or a folder of images")
    images.add_argument("--gt-png", default=None, metavar="PNG|DIR",
                        help="KITTI 16-bit ground-truth depth PNG(s) (metres x 256, 0 = none) of the image(s)")
    images.add_argument("--velodyne", default=None, metavar="BIN|DIR",
                        help="raw KITTI Velodyne scan(s) (.bin), projected into the camera with --calib")
    images.add_argument("--calib", default=None, metavar="DIR",
                        help="KITTI calibration folder (calib_cam_to_cam.txt, calib_velo_to_cam.txt, "
                             "calib_imu_to_velo.txt): K = P_rect of --camera scaled to the image")
    images.add_argument("--camera", default="02", choices=["00", "01", "02", "03"],
                        help="KITTI camera of the images (default 02, the left colour camera)")
    images.add_argument("--intrinsics", type=float, nargs=4, default=None, metavar=("FX", "FY", "CX", "CY"),
                        help="camera intrinsics of the image in pixels (instead of --calib's P_rect)")
    parser.add_argument("--checkpoint", default=None,
                        help="model checkpoint (.pt); default: the shipped model; 'random': an untrained model")
    parser.add_argument("--baseline-checkpoint", default=None,
                        help="also score this model's depth on the same frames, side by side: the vision-only "
                             "baseline dynadepth_core/models/vision_only.pt (scale-ratio histogram, paper Fig. 1b) "
                             "or a previous model (compare mode)")
    parser.add_argument("--json", default=None, help="write the metrics JSON here (atomically)")
    parser.add_argument("--report", default=None, help="write an HTML report with PNG figures into this folder")
    parser.add_argument("--run-dir", default=None, help="training run folder: its CSV log gives the training curves")
    parser.add_argument("--max-frames", type=int, default=None, help="evaluate only the first N frames")
    parser.add_argument("--degrade", default="none", choices=["none", "illumination", "moving-objects"],
                        help="degrade the images on the fly, deterministically (paper Table 4)")
    parser.add_argument("--degrade-seed", type=int, default=0, help="seed of the degradation draw")
    parser.add_argument("--gt-topic", default=None,
                        help=f"ground-truth depth topic: an Image (32FC1/16UC1) or a PointCloud2 lidar scan "
                             f"(projected into the camera); default {DEFAULT_TOPICS.gt_depth}")
    parser.add_argument("--crop", default="garg", choices=["garg", "none"], help="evaluation crop (default garg)")
    parser.add_argument("--max-depth", type=float, default=80.0, help="ground-truth cap in metres (default 80)")
    parser.add_argument("--min-depth", type=float, default=1e-3, help="ground-truth floor in metres (default 1e-3)")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"], help="inference device")
    parser.add_argument("--precision", default=None, choices=["auto", "fp32", "bf16", "fp16"],
                        help="inference precision (default auto: bf16 on AMX/avx512_bf16 CPUs, fp16 on CUDA)")
    parser.add_argument("--backend", default=None, choices=["auto", "eager", "compile", "jit", "onnxruntime"],
                        help="inference backend (default auto: jit on CPU, eager on CUDA; docs/PERFORMANCE.md)")
    parser.add_argument("--estimator-config", default=None, metavar="YAML",
                        help="YAML of EstimatorConfig fields (docs/ESTIMATOR.md), e.g. p0_vel_var or imu_noise; "
                        "--precision, --backend and --input-size override it")
    parser.add_argument("--random-preset", default=None, help="model preset of --checkpoint random (cpu, paper)")
    parser.add_argument("--input-size", type=int, nargs=2, metavar=("H", "W"), default=None,
                        help="network input size (multiples of 32); default: the checkpoint's")
    parser.add_argument("--topics", default=None, metavar="MAPPING",
                        help="topic/frame mapping of bags from other tools: kitti2bag, kitti2mcap, dynadepth_kitti "
                             "(config/mappings/) or a YAML path; default: detected from the bag's topics")
    parser.add_argument("--image-topic", default=None, help=f"camera topic (default {DEFAULT_TOPICS.image})")
    parser.add_argument("--camera-info-topic", default=None, help=f"default {DEFAULT_TOPICS.camera_info}")
    parser.add_argument("--imu-topic", default=None, help=f"default {DEFAULT_TOPICS.imu}")
    parser.add_argument("--odom-topic", default=None, help=f"ground-truth odometry (default {DEFAULT_TOPICS.gt_odom})")
    parser.add_argument("--overwrite", action="store_true", help="replace existing --json/--report outputs")
    parser.add_argument("--samples", type=int, default=4, help="frames shown in the report's depth strip")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _options(args: argparse.Namespace) -> Any:
    from dynadepth_core.evaluation.runner import EvalOptions

    topics = replace(DEFAULT_TOPICS, **{field: getattr(args, opt) for opt, field in _TOPIC_OPTIONS.items()
                                        if getattr(args, opt)})
    estimator = _options_estimator(args)
    return EvalOptions(
        bag=Path(args.bag), checkpoint=args.checkpoint, baseline_checkpoint=args.baseline_checkpoint,
        max_frames=args.max_frames, degrade=args.degrade, degrade_seed=args.degrade_seed, gt_topic=args.gt_topic,
        crop=args.crop, min_depth=args.min_depth, max_depth=args.max_depth, device=args.device, topics=topics,
        mapping=args.topics,
        report_samples=args.samples, estimator_options=estimator, progress=not args.no_progress,
    )


def _options_estimator(args: argparse.Namespace) -> dict[str, Any]:
    estimator: dict[str, Any] = {}
    if args.estimator_config:
        from dynadepth_core.estimator.config import read_estimator_yaml

        estimator.update(read_estimator_yaml(args.estimator_config))
    if args.random_preset:
        estimator["random_preset"] = args.random_preset
    if args.input_size:
        estimator["input_size"] = tuple(args.input_size)
    for key in ("precision", "backend"):
        if getattr(args, key):
            estimator[key] = getattr(args, key)
    return estimator


def _image_options(args: argparse.Namespace) -> Any:
    from dynadepth_core.evaluation.image_eval import ImageEvalOptions

    bag_only = [flag for flag, value in (("--degrade", args.degrade != "none"), ("--gt-topic", args.gt_topic),
                                         ("--topics", args.topics), ("--run-dir", args.run_dir)) if value]
    if bag_only:
        raise EvaluationError(f"{', '.join(bag_only)} only work with --bag, not with --image")
    estimator: dict[str, Any] = _options_estimator(args)
    return ImageEvalOptions(
        image=Path(args.image), gt_png=None if args.gt_png is None else Path(args.gt_png),
        velodyne=None if args.velodyne is None else Path(args.velodyne),
        calib=None if args.calib is None else Path(args.calib),
        intrinsics=None if args.intrinsics is None else tuple(args.intrinsics), camera=args.camera,
        checkpoint=args.checkpoint, baseline_checkpoint=args.baseline_checkpoint, crop=args.crop,
        min_depth=args.min_depth, max_depth=args.max_depth, device=args.device, max_frames=args.max_frames,
        report_samples=args.samples, estimator_options=estimator,
    )


def _print_image_summary(summary: dict[str, Any]) -> None:
    from dynadepth_core.evaluation.image_eval import depth_rows

    names = {"model": summary["checkpoint"], "baseline": (summary.get("baseline") or {}).get("checkpoint")}
    print(f"images {summary['frames']}  (crop {summary['depth']['crop']}, "
          f"{summary['depth']['min_depth_m']} < gt < {summary['depth']['max_depth_m']} m)")
    for label in ("model", "baseline"):
        if names[label]:
            print(f"  {label}: {names[label]}")
    print("model      gt        mode           abs_rel sq_rel   rmse rmse_log    a1     a2     a3   scale")
    for label, kind, mode, row in depth_rows(summary):
        ratio = row["scale_ratio"]
        scale = f"{ratio['mean']:6.3f}" if mode == "metric" else ""
        print(f"  {label:<9}{kind:<10}{mode:<14}" + " ".join(f"{row[k]:6.3f}" for k in DEPTH_KEYS) + f" {scale}")


def _print_summary(summary: dict[str, Any]) -> None:
    def f(v: Any) -> str:
        return "   n/a" if v is None else f"{v:6.3f}"

    depth = summary["depth"]
    print(f"frames {summary['frames']}  (gt depth: {depth.get('gt_kind')})")
    print("depth          abs_rel sq_rel   rmse rmse_log    a1     a2     a3")
    for mode in ("median_scaled", "metric"):
        row = depth[mode]
        print(f"  {mode:<13}" + " ".join(f(row[k]) for k in DEPTH_KEYS))
    ratio = depth["scale_ratio"]
    print(f"  scale ratio median(gt)/median(pred): {f(ratio['mean'])} ± {f(ratio['std'])}")
    online = summary.get("estimator", {}).get("online_scale")
    if online is not None:
        print(f"  online scale ({online.get('mode')}): {f(online['estimate'])} ± {f(online['rel_std'])} (relative), "
              f"windows used {online['windows_used']}, rejected {online['windows_rejected']}, "
              f"applied from result {online['first_applied_result']}")
        after = summary.get("depth_online_scaled")
        if after is not None:
            row = after["metric"]
            print(f"  {'metric, scaled':<13}" + " ".join(f(row[k]) for k in DEPTH_KEYS)
                  + f"   (the {after['images']} frames after it applied; scale ratio "
                  f"{f(after['scale_ratio']['mean'])} ± {f(after['scale_ratio']['std'])})")
    print("ego-motion     rpe_t[m] rpe_r[deg] ate[m]  nees")
    for source, block in summary["ego_motion"].items():
        print(f"  {source:<13}" + " ".join(f(block.get(k)) for k in ("rpe_trans_m", "rpe_rot_deg", "ate_m", "nees")))
    common = summary.get("ego_motion_common")
    if common:  # the filter against each sensor alone, on the intervals they all have
        print(f"  same {common['intervals']} of {common['of']} intervals, rpe_t[m]: "
              + "  ".join(f"{s} {f(common[s]['rpe_trans_m'])}" for s in common["sources"]))
    yaw = summary.get("estimator", {}).get("mount_yaw")
    if yaw is not None:  # nonholonomic_yaw_estimate: the direction of travel learned from the tracks
        print(f"  learned yaw of travel in base_link: {yaw['yaw_deg']:+.3f} ± {yaw['std_deg']:.3f} deg "
              f"({yaw['updates']} intervals, {yaw['rejected']} gated)")


def run(args: argparse.Namespace) -> int:
    """Run `dynadepth eval`."""
    from dynadepth_core.evaluation.report import write_report
    from dynadepth_core.evaluation.runner import run_evaluation
    from dynadepth_core.evaluation.summary import summarize, write_json_atomic

    for out in (args.json, args.report):
        if out and Path(out).exists() and not args.overwrite:
            raise EvaluationError(f"output {out} exists: choose another path or pass --overwrite")
    if (args.bag is None) == (args.image is None):
        raise EvaluationError("give either --bag BAG or --image IMG|DIR (with --gt-png/--velodyne and --calib)")
    if args.image is not None:
        return _run_images(args)
    image_only = [f for f, v in (("--gt-png", args.gt_png), ("--velodyne", args.velodyne), ("--calib", args.calib),
                                 ("--intrinsics", args.intrinsics)) if v is not None]
    if image_only:
        raise EvaluationError(f"{', '.join(image_only)} only work with --image, not with --bag")

    evaluation = run_evaluation(_options(args))
    summary = summarize(evaluation)
    if args.json:
        print(f"wrote {write_json_atomic(args.json, summary)}", file=sys.stderr)
    if args.report:
        print(f"wrote {write_report(evaluation, summary, args.report, args.run_dir)}", file=sys.stderr)
    _print_summary(summary)
    return 0


def _run_images(args: argparse.Namespace) -> int:
    from dynadepth_core.evaluation.image_eval import run_image_evaluation, summarize_images
    from dynadepth_core.evaluation.report import write_image_report
    from dynadepth_core.files import write_json_atomic

    evaluation = run_image_evaluation(_image_options(args))
    summary = summarize_images(evaluation)
    if args.json:
        print(f"wrote {write_json_atomic(args.json, summary)}", file=sys.stderr)
    if args.report:
        print(f"wrote {write_image_report(evaluation, summary, args.report)}", file=sys.stderr)
    _print_image_summary(summary)
    return 0
