"""``dynadepth calibrate``: the sensor-only calibrations of a trained checkpoint (no ground truth).

The depth net's level (``ModelConfig.depth_scale``: image tracks lifted with the net's depth against the IMU
propagated from the GNSS speed) and the pose net's per-axis covariance (``pose_cov_scale``), fitted on bags of
the rig the model will run on, written to a new checkpoint (``training.calibration.calibrate_checkpoint``;
docs/TRAINING.md, "Covariance calibration from sensors" and "The depth level from sensors"). The recipe
(``make model``) runs the same after training.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``dynadepth calibrate``."""
    parser.add_argument("--checkpoint", required=True, help="trained checkpoint (RUN/checkpoints/last.pt or model.pt)")
    parser.add_argument("--val-bag", nargs="+", required=True, metavar="BAG",
                        help="bags with IMU and GNSS velocity (no ground truth needed), not trained on")
    parser.add_argument("--level-bag", nargs="+", default=None, metavar="BAG",
                        help="bags for the depth level, of the camera and image size the model will run with "
                             "(default: the --val-bag bags)")
    parser.add_argument("--no-depth-level", action="store_true", help="fit the covariance factors only")
    parser.add_argument("--out", required=True, help="calibrated checkpoint to write (atomic)")


def run(args: argparse.Namespace) -> int:
    """Run ``dynadepth calibrate``."""
    from dynadepth_core.training.calibration import calibrate_checkpoint
    from dynadepth_core.training.errors import TrainingError

    out = Path(args.out)
    if out.resolve() == Path(args.checkpoint).resolve():
        raise TrainingError(f"--out {out} is the input checkpoint: write the calibrated one beside it")
    result = calibrate_checkpoint(Path(args.checkpoint), [Path(b) for b in args.val_bag], out,
                                  depth_level=not args.no_depth_level,
                                  level_bags=[Path(b) for b in args.level_bag] if args.level_bag else None)
    level = result["depth_level"]
    if level is not None:
        per_bag = ", ".join(f"{v:+.2f} %" for v in level["level_per_bag_pct"].values())
        print(f"depth level: the tracks' steps {level['level_before_pct']:+.2f} % against the sensors over "
              f"{level['intervals']} intervals (per bag {per_bag}; spread {level['spread_pct']:.1f} %) -> "
              f"depth_scale {level['depth_scale']:.4f}")
    print("pose_cov_scale (rx ry rz tx ty tz): " + " ".join(f"{k:.3g}" for k in result["pose_cov_scale"]))
    print(f"wrote {out}")
    return 0
