"""``dynadepth euroc2bag``: a EuRoC / ASL folder (``mav0``: cam0, [cam1], imu0, ground truth) -> rosbag2 bag."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of ``dynadepth euroc2bag``."""
    parser.add_argument("--asl", type=Path, required=True,
                        help="the ASL folder: a EuRoC/TUM-VI sequence's mav0/ (or the folder holding mav0/)")
    parser.add_argument("--out", type=Path, required=True, help="output bag directory (must not exist)")
    parser.add_argument("--stereo", action="store_true", help="also write cam1 (/cam1/image_raw, /cam1/camera_info)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--distro", choices=("humble", "jazzy", "kilted"), default="humble",
                        help="typestore of the written messages (bag format version 8 either way)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output bag")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Convert, print the summary."""
    from dynadepth_core.data.euroc.converter import EurocOptions, convert_asl

    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s", stream=sys.stderr)
    opts = EurocOptions(asl_dir=args.asl, out_dir=args.out, stereo=args.stereo, storage=args.storage,
                        distro=args.distro, overwrite=args.overwrite, progress=not args.no_progress)
    summary = convert_asl(opts)
    print(f"dynadepth euroc2bag: wrote {args.out}")
    print(summary.format())
    return 0
