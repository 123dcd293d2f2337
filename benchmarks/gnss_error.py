"""Each drive's GNSS speed error against the ground truth (evaluation only; docs/RESULTS.md, issue #15).

    python -m benchmarks.gnss_error BAG [BAG ...] [--sigma-bias 0.03]

Prints, per bag, the mean and standard deviation of ``|v_gnss| - |v_true|`` over the drive
(``/gnss/velocity`` against ``/ground_truth/odom`` interpolated to the GNSS stamps) and the mean in
units of the simulated bias's sigma. The simulated GNSS error is white noise plus a Gauss-Markov bias
with a 60-s time constant (``data/synthetic/gnss.py``), so over a 6-10 s drive the bias is one draw
per drive: that draw, not the filter, decides how many of a drive's along-track errors fall inside
the published 1 sigma. Ground truth is read here for the score only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def speed_error(bag: Path) -> np.ndarray:
    """``|v_gnss| - |v_true|`` [m/s] at every GNSS epoch of ``bag`` (true speed interpolated)."""
    from rosbags.highlevel import AnyReader

    topics = ("/gnss/velocity", "/ground_truth/odom")
    series: dict[str, list[tuple[int, float]]] = {t: [] for t in topics}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        missing = sorted(set(topics) - {c.topic for c in conns})
        if missing:
            raise SystemExit(f"{bag}: no {', '.join(missing)} topic (a dynadepth synth bag has both)")
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            v = msg.twist.twist.linear
            series[conn.topic].append((stamp, float(np.linalg.norm([v.x, v.y, v.z]))))
    gnss, truth = (np.array(series[t], dtype=np.float64) for t in topics)
    return gnss[:, 1] - np.interp(gnss[:, 0], truth[:, 0], truth[:, 1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bags", nargs="+", type=Path)
    ap.add_argument("--sigma-bias", type=float, default=0.03, help="the simulated bias sigma [m/s] (synth default)")
    args = ap.parse_args(argv)
    for bag in args.bags:
        e = speed_error(bag)
        in_sigma = e.mean() / args.sigma_bias
        print(f"{bag.name}: GNSS speed error mean {e.mean():+.4f} m/s (= {in_sigma:+.2f} sigma_bias), "
              f"std {e.std():.4f} m/s, {e.size} epochs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
