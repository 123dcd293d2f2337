"""``dynadepth inspect BAG [BAG ...]``: topics, types, counts, rates, time span, IMU coverage and gaps
per frame interval, and what a training run (``BagDataset`` with the same options) would accept or
reject and why. Damaged / truncated bags are reported with where the damage starts.

Exit status: 0 when every bag is readable and yields at least one training triplet, 1 otherwise,
2 on bad input (missing path, ...), printed as one line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS, BagTopics, FrameIds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of `dynadepth inspect`."""
    parser.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 directory, .mcap/.db3 file or ROS 1 .bag")
    d = DEFAULT_TOPICS
    parser.add_argument("--image-topic", default=d.image, help=f"Image topic (default {d.image})")
    parser.add_argument("--compressed-topic", default=d.image_compressed,
                        help=f"CompressedImage topic, used without an Image topic (default {d.image_compressed})")
    parser.add_argument("--camera-info-topic", default=d.camera_info, help=f"default {d.camera_info}")
    parser.add_argument("--imu-topic", default=d.imu, help=f"default {d.imu}")
    parser.add_argument("--tf-static-topic", default=d.tf_static, help=f"default {d.tf_static}")
    parser.add_argument("--gt-depth-topic", default=d.gt_depth, help=f"default {d.gt_depth}")
    parser.add_argument("--gt-odom-topic", default=d.gt_odom, help=f"default {d.gt_odom}")
    parser.add_argument("--max-imu-gap-s", type=float, default=0.05,
                        help="reject frame intervals with an IMU gap longer than this [s] (default 0.05)")
    parser.add_argument("--min-imu-samples", type=int, default=None,
                        help="minimum IMU samples inside a frame interval (default: half the expected)")
    parser.add_argument("--time-offset-ns", type=int, default=0,
                        help="camera-IMU clock offset, t_imu = t_cam + offset [ns] (default 0)")
    parser.add_argument("--typestore", default=None,
                        help="typestore for bags without message definitions: humble, jazzy, kilted, noetic")
    parser.add_argument("--topics", default=None, metavar="MAPPING",
                        help="topic/frame mapping of bags from other tools: kitti2bag, kitti2mcap, dynadepth_kitti "
                             "(config/mappings/) or a YAML path; default: detected from the bag's topics")
    parser.add_argument("--intervals", action="store_true", help="print every frame interval, not only rejections")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the reports as JSON")


def _topics_for(
    bag: str, explicit: BagTopics, mapping: str | None, typestore: str | None
) -> tuple[BagTopics, FrameIds]:
    """Apply ``--topics`` (or a mapping detected from the bag's topic names) to the explicit options."""
    from dynadepth_core.data.bag_reader import BagReader
    from dynadepth_core.data.topic_mapping import resolve_topics

    try:
        with BagReader(bag, default_typestore=typestore) as reader:
            available = list(reader.topics())
    except Exception:  # a damaged bag: let inspect_bag report it with the explicit names
        return explicit, DEFAULT_FRAMES
    topics, found = resolve_topics(explicit, mapping, available)
    if found is not None and found.name != "dynadepth":
        print(f"dynadepth inspect: {bag}: reading with topic mapping {found.name!r}", file=sys.stderr)
        if (warning := found.low_rate_warning()) is not None:
            print(f"dynadepth inspect: warning: {warning}", file=sys.stderr)
    return topics, (found.frames if found is not None else DEFAULT_FRAMES)


def run(args: argparse.Namespace) -> int:
    """Run `dynadepth inspect`."""
    from dynadepth_core.data.bag_inspect import format_report, inspect_bag

    topics = BagTopics(
        image=args.image_topic, image_compressed=args.compressed_topic, camera_info=args.camera_info_topic,
        imu=args.imu_topic, tf_static=args.tf_static_topic, gt_depth=args.gt_depth_topic, gt_odom=args.gt_odom_topic,
    )
    reports = []
    status = 0
    for bag in args.bags:
        bag_topics, bag_frames = _topics_for(bag, topics, args.topics, args.typestore)
        rep = inspect_bag(
            bag, topics=bag_topics, frames=bag_frames, max_imu_gap_s=args.max_imu_gap_s,
            min_imu_samples=args.min_imu_samples,
            time_offset_ns=args.time_offset_ns, default_typestore=args.typestore, progress=sys.stderr.isatty(),
        )
        print(format_report(rep, show_intervals=args.intervals))
        reports.append(rep)
        if rep.get("damage") or not rep.get("intervals", {}).get("triplets", {}).get("accepted"):
            status = 1
    if args.json is not None:
        from dynadepth_core.files import write_json_atomic

        write_json_atomic(args.json, reports if len(reports) > 1 else reports[0])
    return status
