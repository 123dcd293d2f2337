"""How much metric scale each velocity source hands the depth net (issue #18, RESULTS.md).

    python -m benchmarks.eval_velocity_sources --bag BAG [BAG ...] [--json OUT]

For every frame interval of the bags, the IMU warp's translation (paper Eq. 4-5,
``imu.motion.camera_centric_motion``) is computed with v and g from each training source and
compared with the ground-truth relative pose (read here for evaluation only):

* ``oracle``   -- the simulator's exact v, g (the first shipped model's source; upper bound);
* ``gnss``     -- GNSS speed along the vehicle's forward axis, g from Eq. 5 (the shipped default);
* ``gnss, constant velocity`` -- the same v with the accelerometer term removed (``alpha`` and
  ``beta`` replaced by pure gravity: zero motion acceleration): what the accelerometer itself
  contributes to the translation.

Printed per source: median |error| of the interval translation [mm], its RMS, and the scale the
depth net would learn from it, median(|p_gt|) / median(|p_source|) (1 = metric).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dynadepth_core.data.dataset import BagDataset
from dynadepth_core.data.sample import Sample, collate
from dynadepth_core.files import write_json_atomic
from dynadepth_core.imu.motion import camera_centric_motion
from dynadepth_core.training.velocity import NhcParams, gnss_vehicle_vg, oracle_vg


def source_errors(batch: Sample) -> dict[str, dict[str, float]]:
    """Interval-translation errors of each source against the GT ``T_ck_ck1`` for one collated batch."""
    if batch.gt is None or batch.gt.T_ck_ck1 is None:
        raise SystemExit("the bags have no /ground_truth/odom to compare the sources with")
    T_cb = batch.T_cb.double()
    pre = batch.to(dtype=torch.float64).next.preintegration()
    p_gt = batch.gt.T_ck_ck1.double()[:, :3, 3]
    gn = gnss_vehicle_vg(batch, "next", NhcParams())
    orc = oracle_vg(batch, "next", 1e-4, 1e-8)
    out: dict[str, dict[str, float]] = {}
    R_bc = T_cb[:, :3, :3].transpose(-1, -2)
    dt = pre.dt[:, None]
    g_b = (R_bc @ gn.g.double()[..., None])[..., 0]
    pre_cv = dataclasses.replace(pre, alpha=0.5 * g_b * dt**2, beta=g_b * dt)
    cases = {
        "oracle": (pre, orc.v.double(), orc.g.double()),
        "gnss": (pre, gn.v.double(), gn.g.double()),
        "gnss, constant velocity": (pre_cv, gn.v.double(), gn.g.double()),
    }
    for name, (p_i, v, g) in cases.items():
        p = camera_centric_motion(p_i, T_cb, v, g)[:, :3, 3]
        err = (p - p_gt).norm(dim=1).numpy()
        out[name] = {
            "median_err_mm": float(np.median(err) * 1e3),
            "rms_err_mm": float(np.sqrt(np.mean(err**2)) * 1e3),
            "scale": float(np.median(p_gt.norm(dim=1).numpy()) / np.median(p.norm(dim=1).numpy())),
            "intervals": int(err.size),
        }
    step = float(np.median(p_gt.norm(dim=1).numpy()))
    out["_step_m"] = {"median_step_m": step}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bag", nargs="+", required=True, type=Path)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    results: dict[str, Any] = {}
    for bag in args.bag:
        ds = BagDataset(bag, 96, 320, with_gt=True)
        batch = collate([ds[i] for i in range(len(ds))])
        results[bag.name] = source_errors(batch)
        print(f"{bag.name} (median step {results[bag.name]['_step_m']['median_step_m']:.3f} m)")
        for name, r in results[bag.name].items():
            if name.startswith("_"):
                continue
            print(f"  {name:26s} median {r['median_err_mm']:7.1f} mm  rms {r['rms_err_mm']:7.1f} mm  "
                  f"scale {r['scale']:.4f}  ({r['intervals']} intervals)")
    if args.json:
        write_json_atomic(args.json, results)
    print(json.dumps({"bags": len(results)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
