"""`dynadepth synth`: render a synthetic camera+IMU drive into a rosbag2 bag (docs/SYNTHETIC.md)."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

from dynadepth_core.data.synthetic.errors import SynthError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of `dynadepth synth`."""
    parser.add_argument("--out", required=True, type=Path, help="bag directory to create")
    parser.add_argument("--seed", type=int, default=0, help="world/motion/noise seed (default 0)")
    parser.add_argument("--frames", type=int, default=200, help="camera frames (default 200 = 20 s at 10 Hz)")
    parser.add_argument("--width", type=int, default=640, help="image width [px] (default 640)")
    parser.add_argument("--height", type=int, default=192, help="image height [px] (default 192)")
    parser.add_argument("--camera-rate", type=float, default=10.0, help="camera rate [Hz] (default 10)")
    parser.add_argument("--imu-rate", type=float, default=100.0, help="IMU rate [Hz] (default 100, up to 1000)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage (default mcap)")
    parser.add_argument(
        "--distro",
        choices=("humble", "jazzy", "kilted"),
        default="humble",
        help="typestore of the embedded message definitions (default humble)",
    )
    parser.add_argument(
        "--degrade",
        choices=("none", "illumination", "moving-objects"),
        default="none",
        help="vision degradation (paper Table 4)",
    )
    parser.add_argument(
        "--style",
        type=int,
        default=None,
        help="scene style index 0-3 (downtown, suburb, old_town, industrial); default by seed",
    )
    parser.add_argument(
        "--world",
        choices=("default", "randomized", "heldout"),
        default="default",
        help="world family: default (the four styles), randomized (domain-randomized city with turns, "
        "for training) or heldout (settings never drawn by randomized, for testing); docs/SYNTHETIC.md",
    )
    parser.add_argument(
        "--motion",
        choices=("vehicle", "handheld", "drone"),
        default="vehicle",
        help="ego motion: vehicle (the world's drive, default), handheld (6-DoF walk: 1-1.5 m/s, gait sways "
        "of 2-4 cm, rotations up to ~1 rad/s about every axis) or drone (EuRoC MAV-like: the same path with "
        "0.4-1.0 m lateral and 0.2-0.5 m vertical weaves at 0.1-0.35 Hz, 1.5-3 m high); any --world",
    )
    parser.add_argument(
        "--fx-over-w", type=float, default=None,
        help="randomized/heldout worlds: focal length as a fraction of the image width (fy = fx) instead of "
        "the drawn one, the rest of the drive unchanged (e.g. your camera's fx / W; docs/SYNTHETIC.md)",
    )
    parser.add_argument(
        "--side-slip", action="store_true",
        help="--motion vehicle: the body yawed off its direction of travel by a steady 0.2-0.7 deg (a mounting "
        "yaw) plus ~0.28 deg RMS of slow slip, as a real car's OXTS shows (~0.09 m/s sideways at 10 m/s); "
        "off by default, so seeded drives stay as they were (docs/SYNTHETIC.md)",
    )
    parser.add_argument("--kitti-raw", type=Path, default=None, help="also write the drive in KITTI raw layout here")
    parser.add_argument(
        "--compressed",
        choices=("png", "jpeg"),
        default=None,
        help="write /camera/image_raw/compressed instead of raw rgb8 images",
    )
    parser.add_argument("--no-gnss", action="store_true", help="no /gnss/velocity topic (a robot without GNSS)")
    parser.add_argument(
        "--gnss-noise", type=float, default=0.05,
        help="GNSS velocity white noise per axis [m/s] (default 0.05; plus a 0.03 m/s Gauss-Markov bias)",
    )
    parser.add_argument("--noise-free-imu", action="store_true", help="exact IMU (no white noise, zero biases)")
    parser.add_argument("--rig", type=Path, default=None, help="rig YAML (default config/rig_synthetic.yaml)")
    parser.add_argument("--supersample", type=int, default=2, help="supersamples per pixel and axis (default 2)")
    parser.add_argument("--workers", type=int, default=2, help="rendering processes, one torch thread each (default 2)")
    parser.add_argument("--preview", type=Path, default=None, help="write a PNG strip of frames + GT depth")
    parser.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def run(args: argparse.Namespace) -> int:
    """Run `dynadepth synth`."""
    from dynadepth_core.data.synthetic.drive import DriveConfig, Frame, SyntheticDrive, write_bag
    from dynadepth_core.data.synthetic.gnss import GnssModel
    from dynadepth_core.data.synthetic.rig import load_rig

    if args.out.exists() and not args.overwrite:
        raise SynthError(f"output {args.out} exists already: choose another --out or pass --overwrite")
    cfg = DriveConfig(
        seed=args.seed,
        frames=args.frames,
        width=args.width,
        height=args.height,
        camera_rate_hz=args.camera_rate,
        imu_rate_hz=args.imu_rate,
        degrade=args.degrade,
        noise_free_imu=args.noise_free_imu,
        supersample=args.supersample,
        style_index=args.style,
        world=args.world,
        motion=args.motion,
        rig=load_rig(args.rig),
        render_right=args.kitti_raw is not None,  # KITTI layout has image_03 (right camera)
        gnss=None if args.no_gnss else GnssModel(sigma_white_mps=args.gnss_noise),
        fx_over_w=args.fx_over_w,
        side_slip=args.side_slip,
    )
    if args.workers < 1:
        raise SynthError(f"--workers {args.workers}: use 1 or more processes")
    import torch

    torch.set_num_threads(1)
    drive = SyntheticDrive(cfg)
    hooks: list[Callable[[Frame], None]] = []
    kitti = None
    if args.kitti_raw is not None:
        from dynadepth_core.data.synthetic.kitti_raw import KittiRawWriter

        kitti = KittiRawWriter(args.kitti_raw, drive, overwrite=args.overwrite)
        hooks.append(kitti.add_frame)
    preview = None
    if args.preview is not None:
        from dynadepth_core.data.synthetic.preview import PreviewCollector

        preview = PreviewCollector(cfg.frames)
        hooks.append(preview.add_frame)

    def on_frame(fr: Frame) -> None:
        for h in hooks:
            h(fr)

    t0 = time.perf_counter()
    try:
        counts = write_bag(
            drive,
            args.out,
            storage=args.storage,
            compressed=args.compressed,
            overwrite=args.overwrite,
            distro=args.distro,
            on_frame=on_frame,
            workers=args.workers,
        )
    except BaseException:
        if kitti is not None:
            kitti.abort()
        raise
    if kitti is not None:
        kitti.finish()
    if preview is not None:
        preview.save(args.preview)
    dt = time.perf_counter() - t0
    print(f"wrote {args.out} ({args.storage}, style {drive.scene.style.name}, seed {cfg.seed}) in {dt:.1f} s:")
    for topic, n in sorted(counts.items()):
        print(f"  {topic:<32} {n}")
    if kitti is not None:
        print(f"  KITTI raw layout in {args.kitti_raw}")
    if preview is not None:
        print(f"  preview {args.preview}")
    return 0
