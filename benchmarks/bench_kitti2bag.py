"""Benchmark: `dynadepth kitti2bag` conversion speed (frames/s and MB/s) on a KITTI-layout drive.

Usage: ``.venv/bin/python -m benchmarks.bench_kitti2bag [--frames 40] [--width 1242] [--height 375]
[--cameras 02,03] [--out out/bench/kitti2bag.json]``

The drive is written by ``dynadepth synth --kitti-raw`` at KITTI's image size (1242x375 by default),
then converted with the 100 Hz extract OXTS into mcap and sqlite3 in the same run, so the two
storages are compared side by side. Conversion time excludes rendering. The machine load at the
start is printed: the numbers are only comparable at similar load.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from dynadepth_core.cli.main import main as cli_main
from dynadepth_core.data.kitti.converter import ConvertOptions, convert_drive
from dynadepth_core.files import write_json_atomic


def main() -> None:
    """Render once, convert per storage, print a table and write JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--width", type=int, default=1242)
    ap.add_argument("--height", type=int, default=375)
    ap.add_argument("--cameras", default="02,03")
    ap.add_argument("--out", type=Path, default=Path("out/bench/kitti2bag.json"))
    args = ap.parse_args()
    load = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        code = cli_main(
            [
                "synth",
                "--out",
                str(root / "truth"),
                "--frames",
                str(args.frames),
                "--width",
                str(args.width),
                "--height",
                str(args.height),
                "--seed",
                "7",
                "--kitti-raw",
                str(root / "raw"),
            ]
        )
        assert code == 0, "synth failed"
        day = next((root / "raw").iterdir())
        sync, extract = next(day.glob("*_sync")), next(day.glob("*_extract"))
        cams = tuple(c.strip() for c in args.cameras.split(","))
        for storage in ("mcap", "sqlite3"):
            t0 = time.perf_counter()
            summary = convert_drive(
                ConvertOptions(
                    drive_dir=sync,
                    calib_dir=day,
                    out_dir=root / f"bag_{storage}",
                    extract_dir=extract,
                    cameras=cams,
                    storage=storage,
                    progress=False,
                )
            )
            wall = time.perf_counter() - t0
            images = sum(summary.frames.values())
            rows.append(
                {
                    "storage": storage,
                    "images": images,
                    "imu_samples": summary.imu_samples,
                    "seconds": wall,
                    "frames_per_s": images / wall,
                    "mb": summary.bytes_written / 1e6,
                    "mb_per_s": summary.bytes_written / 1e6 / wall,
                }
            )
    print(
        f"kitti2bag conversion, {args.frames} frames x {len(cams)} cameras at {args.width}x{args.height}, "
        f"load average {load:.1f} (2-core machine)"
    )
    print(f"{'storage':<8} {'images':>6} {'IMU':>6} {'s':>7} {'img/s':>7} {'MB':>7} {'MB/s':>7}")
    for r in rows:
        print(
            f"{r['storage']:<8} {r['images']:>6} {r['imu_samples']:>6} {r['seconds']:>7.2f} {r['frames_per_s']:>7.1f} "
            f"{r['mb']:>7.1f} {r['mb_per_s']:>7.1f}"
        )
    print(f"sqlite3 / mcap time ratio: {rows[1]['seconds'] / rows[0]['seconds']:.2f}")
    write_json_atomic(args.out, {"load_average": load, "rows": rows})


if __name__ == "__main__":
    main()
