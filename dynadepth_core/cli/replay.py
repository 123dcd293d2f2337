"""`dynadepth replay`: the node's estimator offline on a bag, its output topics written into a bag.

Same estimator as ``depth_node`` (``dynadepth_core.estimator``), no DDS: deterministic and as fast
as the model runs. Output topics: see :mod:`dynadepth_core.estimator.replay`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dynadepth_core.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of `dynadepth replay`."""
    parser.add_argument("--bag", required=True, type=Path, help="input bag (rosbag2 dir, .mcap/.db3, ROS 1 .bag)")
    parser.add_argument("--out", required=True, type=Path, help="output bag directory to create")
    parser.add_argument("--checkpoint", default=None,
                        help="model checkpoint .pt (default: the shipped model; 'random' = untrained, for tests)")
    parser.add_argument("--config", type=Path, default=None,
                        help="YAML of EstimatorConfig fields (docs/ESTIMATOR.md); options below override it")
    parser.add_argument("--precision", choices=("auto", "fp32", "bf16", "fp16"), default=None,
                        help="inference precision (default auto: bf16 on AMX/avx512_bf16 CPUs, fp16 on CUDA)")
    parser.add_argument("--backend", choices=("auto", "eager", "compile", "jit", "onnxruntime"), default=None,
                        help="inference backend (default auto: jit on CPU, eager on CUDA; docs/PERFORMANCE.md)")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None, help="inference device")
    parser.add_argument("--input-size", type=int, nargs=2, metavar=("H", "W"), default=None,
                        help="network input size (default: the checkpoint's)")
    parser.add_argument("--depth-at-model-resolution", action="store_true",
                        help="write depth at the network resolution instead of the input image's")
    parser.add_argument("--rig", type=Path, default=None,
                        help="rig YAML with the camera-IMU extrinsics (default: the bag's /tf_static)")
    parser.add_argument("--time-offset-ns", type=int, default=None, help="camera-IMU offset, t_imu = t_cam + offset")
    parser.add_argument("--no-imu", action="store_true", help="ignore the IMU (vision-only odometry)")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after N images")
    parser.add_argument("--image-topic", default=None, help="image topic (default /camera/image_raw[/compressed])")
    parser.add_argument("--camera-info-topic", default=None, help="camera_info topic (default /camera/camera_info)")
    parser.add_argument("--imu-topic", default=None, help="IMU topic (default /imu/data)")
    parser.add_argument("--topics", default=None, metavar="MAPPING",
                        help="topic/frame mapping of bags from other tools: kitti2bag, kitti2mcap, dynadepth_kitti "
                             "(config/mappings/) or a YAML path; default: detected from the bag's topics")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="output storage (mcap)")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _config_values(args: argparse.Namespace) -> dict:
    values: dict = {}
    if args.config is not None:
        from dynadepth_core.estimator.config import read_estimator_yaml

        values.update(read_estimator_yaml(args.config))
    for key, value in (("checkpoint", args.checkpoint), ("precision", args.precision), ("backend", args.backend),
                       ("device", args.device),
                       ("input_size", args.input_size), ("time_offset_ns", args.time_offset_ns)):
        if value is not None:
            values[key] = value
    if args.depth_at_model_resolution:
        values["depth_at_input_resolution"] = False
    return values


def run(args: argparse.Namespace) -> int:
    """Run `dynadepth replay`."""
    from dynadepth_core.data.bag_reader import BagReader
    from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS, BagTopics
    from dynadepth_core.data.topic_mapping import resolve_topics
    from dynadepth_core.estimator import EstimatorConfig
    from dynadepth_core.estimator.replay import replay_bag

    if args.max_frames is not None and args.max_frames < 1:
        raise ConfigError(f"--max-frames must be >= 1, got {args.max_frames}")
    if args.out.exists() and not args.overwrite:
        raise ConfigError(f"output {args.out} exists: choose another --out or pass --overwrite")
    config = EstimatorConfig.from_dict(_config_values(args))
    topics = BagTopics(
        image=args.image_topic or DEFAULT_TOPICS.image,
        image_compressed=args.image_topic or DEFAULT_TOPICS.image_compressed,
        camera_info=args.camera_info_topic or DEFAULT_TOPICS.camera_info,
        imu=args.imu_topic or DEFAULT_TOPICS.imu,
    )
    with BagReader(args.bag) as reader:
        have = reader.topics()
    topics, mapping = resolve_topics(topics, args.topics, have)
    frames = mapping.frames if mapping is not None else DEFAULT_FRAMES
    if mapping is not None and mapping.name != "dynadepth":
        print(f"replay: reading {args.bag} with topic mapping {mapping.name!r}", file=sys.stderr)
        if (warning := mapping.low_rate_warning()) is not None:
            print(f"replay: warning: {warning}", file=sys.stderr)
    total = have.get(topics.image, have.get(topics.image_compressed, ("", 0)))[1]
    if args.max_frames is not None:
        total = min(total, args.max_frames)
    from dynadepth_core.progress import progress_bar

    with progress_bar(total=total, unit="frame", desc="replay", enabled=not args.no_progress) as bar:
        summary = replay_bag(
            args.bag, args.out, config, topics=topics, frames=frames, rig_yaml=args.rig, use_imu=not args.no_imu,
            max_frames=args.max_frames, storage=args.storage, overwrite=args.overwrite, progress=bar.update,
        )
    h, w = summary.input_size
    print(
        f"replay: {summary.frames_out} frames ({summary.vision_only} vision-only, {summary.resets} resets) "
        f"in {summary.wall_s:.1f} s = {summary.rate_hz:.1f} frames/s; {summary.imu_samples} IMU samples; "
        f"model {w}x{h} {summary.precision}; extrinsics from {summary.rig_source}"
    )
    for topic, count in sorted(summary.counts.items()):
        print(f"  {topic}: {count}")
    print(f"wrote {summary.out}")
    return 0
