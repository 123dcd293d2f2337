"""A real car's sideways and vertical velocity, from KITTI's OXTS (issue #15: what ``nonholonomic_std`` should be).

    python -m benchmarks.oxts_lateral DRIVE_DIR [DRIVE_DIR ...]     # KITTI raw *_sync folders (with oxts/)

The wheeled-vehicle profile (``config/estimator/wheeled_vehicle.yaml``) tells the filter that
``base_link`` has no sideways and no vertical velocity, to ``nonholonomic_std`` (0.1 m/s). The
simulated car never slips, so our synthetic drives cannot say whether 0.1 m/s is honest; the OXTS
RT3003 of a real car can: ``vl`` (leftward) and ``vu`` (upward) are its velocity in the
gravity-levelled vehicle axes, to ``vel_accuracy`` (~0.01 m/s). The unit sits on the roof, so ``vl``
also holds the lever arm's ``yaw rate x offset`` and any mounting yaw (``vl`` about ``vf x yaw
error``): the same things a camera's ``base_link`` calibration would carry. Prints, per drive, the
mean, standard deviation, RMS and largest value of ``vl`` and ``vu``, the mean speed and the largest
yaw rate.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def drive_stats(drive: Path) -> dict[str, float]:
    """Side/vertical velocity statistics of one KITTI raw drive's ``oxts/data`` [m/s, rad/s]."""
    from dynadepth_core.data.kitti.oxts import field, read_oxts_file

    files = sorted((drive / "oxts" / "data").glob("*.txt"))
    rows = [r for r in (read_oxts_file(f) for f in files) if r is not None]
    if not rows:
        raise SystemExit(f"oxts_lateral: no readable OXTS records in {drive / 'oxts' / 'data'}: "
                         "pass a KITTI raw drive folder (…_sync) that has oxts/data/*.txt")
    rec = np.stack(rows)
    out: dict[str, float] = {"records": float(len(rows)), "speed_mean": float(np.mean(field(rec, "vf"))),
                             "yaw_rate_max": float(np.abs(field(rec, "wz")).max()),
                             "vel_accuracy_mean": float(np.mean(field(rec, "vel_accuracy")))}
    for name in ("vl", "vu"):
        v = field(rec, name)
        out.update({f"{name}_mean": float(v.mean()), f"{name}_std": float(v.std()),
                    f"{name}_rms": float(np.sqrt(np.mean(v * v))), f"{name}_max_abs": float(np.abs(v).max())})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("drives", nargs="+", type=Path, help="KITTI raw drive folders (with oxts/)")
    args = ap.parse_args(argv)
    print("drive | records | speed [m/s] | vl mean / std / rms / max [m/s] | vu mean / std / rms / max [m/s] | "
          "max yaw rate [rad/s] | vel_accuracy [m/s]")
    for d in args.drives:
        s = drive_stats(d)
        print(f"{d.name} | {s['records']:.0f} | {s['speed_mean']:.2f} | "
              f"{s['vl_mean']:+.3f} / {s['vl_std']:.3f} / {s['vl_rms']:.3f} / {s['vl_max_abs']:.3f} | "
              f"{s['vu_mean']:+.3f} / {s['vu_std']:.3f} / {s['vu_rms']:.3f} / {s['vu_max_abs']:.3f} | "
              f"{s['yaw_rate_max']:.3f} | {s['vel_accuracy_mean']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
