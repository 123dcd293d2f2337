"""``dynadepth kitti2bag``: a KITTI raw drive (synced images + 100 Hz extract OXTS) -> rosbag2 bag."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of ``dynadepth kitti2bag``."""
    parser.add_argument(
        "--drive", type=Path, required=True, help="DATE/DATE_drive_XXXX_sync (rectified, synced images)"
    )
    parser.add_argument(
        "--extract",
        type=Path,
        default=None,
        help="DATE/DATE_drive_XXXX_extract: its oxts/ is the 100 Hz IMU (else 10 Hz synced, warned)",
    )
    parser.add_argument("--calib", type=Path, required=True, help="DATE folder with calib_cam_to_cam.txt etc.")
    parser.add_argument("--out", type=Path, required=True, help="output bag directory (must not exist)")
    parser.add_argument("--cameras", default="02", help="comma-separated cameras, e.g. 02,03 (default 02)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument(
        "--distro",
        choices=("humble", "jazzy", "kilted"),
        default="humble",
        help="typestore of the written messages (bag format version 8 either way)",
    )
    parser.add_argument("--velodyne", action="store_true", help="also write velodyne scans as PointCloud2")
    parser.add_argument("--start", type=int, default=0, help="first frame index")
    parser.add_argument("--frames", type=int, default=None, help="number of frames (default: all)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output bag")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Convert, print the summary."""
    from dynadepth_core.data.kitti.converter import ConvertOptions, convert_drive

    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s", stream=sys.stderr)
    cams = tuple(c.strip().zfill(2) for c in args.cameras.split(",") if c.strip())
    opts = ConvertOptions(
        drive_dir=args.drive,
        calib_dir=args.calib,
        out_dir=args.out,
        extract_dir=args.extract,
        cameras=cams,
        storage=args.storage,
        distro=args.distro,
        velodyne=args.velodyne,
        start=args.start,
        frames=args.frames,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    summary = convert_drive(opts)
    print(f"dynadepth kitti2bag: wrote {args.out}")
    print(summary.format())
    return 0
