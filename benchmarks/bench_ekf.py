"""Benchmark: one camera-centric EKF interval step, and the gain the filter actually applies.

Usage: ``.venv/bin/python -m benchmarks.bench_ekf [--samples 11] [--repeats 50] [--device cpu|cuda]
[--out out/bench/ekf.json]``

Timing: ``fuse_interval`` (propagate over the IMU samples + update + injection) for B=1 and B=8
intervals of ``--samples`` samples, float64 and float32, with 1 torch thread and with torch's
default, plus forward+backward (training) for B=8, one torch ``RecursiveEkf.step``, and the node's
per-frame step (``node_frame_numpy_*``: the same EKF code on the numpy back end, what the estimator
runs each frame; budget: well under 5 ms).
Gains (DESIGN.md pitfall 5): the median measurement-space gain ``||H K||_F / sqrt(6)`` for the
original implementation's constants and for realistic pose-network uncertainties.
Prints two tables and writes JSON atomically. :func:`bench_ekf_step` is the hook for
``benchmarks/bench_preintegration.py``'s ``ekf_step`` section.
"""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import call_times
from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.ekf import ORIGINAL_NOISE, EkfConfig, RecursiveEkf, fuse_interval
from dynadepth_core.files import write_json_atomic
from dynadepth_core.imu import ImuInterval, ImuNoise

KITTI_LIKE_NOISE = ImuNoise()  # the defaults of ImuNoise (an RT3003-class IMU)


def make_intervals(batch: int, samples: int, dtype: torch.dtype, device: str, seed: int = 0) -> ImuInterval:
    """B intervals at 100 Hz: gyro ~ 0.1 rad/s, accel ~ g on z + 0.5 m/s^2."""
    rng = np.random.default_rng(seed)
    stamps = (torch.arange(samples, dtype=torch.int64) * 10_000_000)[None].expand(batch, samples).contiguous()
    gyro = torch.as_tensor(rng.normal(0.0, 0.1, (batch, samples, 3)), dtype=dtype)
    accel = torch.as_tensor(rng.normal(0.0, 0.5, (batch, samples, 3)) + np.array([0.0, 0.0, GRAVITY_M_S2]), dtype=dtype)
    return ImuInterval(stamps, gyro, accel, torch.ones(batch, samples, dtype=torch.bool)).to(device)


def _inputs(batch: int, dtype: torch.dtype, device: str, var_rot: float, var_pos: float) -> dict[str, Any]:
    cov = torch.diag(torch.tensor([var_rot] * 3 + [var_pos] * 3, dtype=dtype)).expand(batch, 6, 6)
    return {
        "T_cb": torch.eye(4, dtype=dtype, device=device),
        "v_ck": torch.tensor([[0.0, 0.0, 10.0]], dtype=dtype, device=device).expand(batch, 3),
        "g_ck": torch.tensor([[0.0, -GRAVITY_M_S2, 0.0]], dtype=dtype, device=device).expand(batch, 3),
        "meas_phi": torch.zeros(batch, 3, dtype=dtype, device=device),
        "meas_p": torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype, device=device).expand(batch, 3),
        "meas_cov": cov.to(device),
    }


def _median_time(fn: Callable[[], object], repeats: int, device: str) -> float:
    return float(np.median(call_times(fn, repeats, device, warmup=True)))


def bench_ekf_step(args: argparse.Namespace) -> dict[str, Any]:
    """Median seconds of one EKF interval step for each configuration (keys ``<what>_B<b>_<dtype>_t<n>``)."""
    samples = getattr(args, "samples", 11)
    repeats = getattr(args, "ekf_repeats", getattr(args, "repeats", 50))
    device = getattr(args, "device", "cpu")
    default_threads = torch.get_num_threads()
    out: dict[str, Any] = {"samples": samples, "device": device}
    thread_options = sorted({1, default_threads}) if device == "cpu" else [default_threads]
    for threads in thread_options:
        torch.set_num_threads(threads)
        for dtype in (torch.float64, torch.float32):
            name = str(dtype).split(".")[-1]
            for batch in (1, 8):
                iv = make_intervals(batch, samples, dtype, device)
                inp = _inputs(batch, dtype, device, 1e-5, 1e-4)

                def step(iv: ImuInterval = iv, inp: dict[str, Any] = inp) -> None:
                    fuse_interval(iv, noise=KITTI_LIKE_NOISE, **inp)

                out[f"fuse_B{batch}_{name}_t{threads}"] = _median_time(step, repeats, device)
            iv = make_intervals(8, samples, dtype, device)
            base = _inputs(8, dtype, device, 1e-5, 1e-4)

            def train_step(iv: ImuInterval = iv, base: dict[str, Any] = base) -> None:
                inp = dict(base)
                inp["meas_p"] = base["meas_p"].clone().requires_grad_(True)
                inp["v_ck"] = base["v_ck"].clone().requires_grad_(True)
                r = fuse_interval(iv, noise=KITTI_LIKE_NOISE, **inp)
                (r.T_ck_ck1.sum() + r.cov_pose.sum()).backward()

            out[f"fuse_fwd_bwd_B8_{name}_t{threads}"] = _median_time(train_step, repeats, device)
        iv1 = make_intervals(1, samples, torch.float64, device)
        inp1 = _inputs(1, torch.float64, device, 1e-5, 1e-4)
        ekf = RecursiveEkf(inp1["T_cb"], inp1["v_ck"], inp1["g_ck"], KITTI_LIKE_NOISE)

        def node_step(ekf: RecursiveEkf = ekf, iv1: ImuInterval = iv1, inp1: dict[str, Any] = inp1) -> None:
            ekf.step(iv1, inp1["meas_phi"], inp1["meas_p"], inp1["meas_cov"])

        out[f"recursive_B1_float64_t{threads}"] = _median_time(node_step, repeats, device)
    torch.set_num_threads(default_threads)
    out.update(bench_node_frame(samples, repeats))
    return out


def bench_node_frame(samples: int, repeats: int) -> dict[str, float]:
    """The node's per-frame filter step: the same EKF code on the numpy back end
    (``estimator.filter_state.fuse_step``, backend ``numpy``: interval slicing + propagate + update +
    carry), plus the IMU-only dead-reckoning twin the estimator runs beside it."""
    from dynadepth_core.estimator.filter_state import fuse_step, initial_state

    iv = make_intervals(1, samples, torch.float64, "cpu")
    inp = _inputs(1, torch.float64, "cpu", 1e-5, 1e-4)
    state = initial_state(inp["v_ck"][0].numpy(), inp["g_ck"][0].numpy(), 1e-2, 1e-4, 1e-8, 1e-2)
    stamps, gyro, accel = iv.stamps_ns[0].numpy(), iv.gyro[0].numpy(), iv.accel[0].numpy()
    args = (stamps, gyro, accel, int(stamps[0]), int(stamps[-1]), np.eye(4))
    meas = (inp["meas_phi"][0].numpy(), inp["meas_p"][0].numpy(), inp["meas_cov"][0].numpy())
    cfg = EkfConfig()

    def fused() -> None:
        fuse_step(state, *args, *meas, KITTI_LIKE_NOISE, cfg, "numpy", 22.5)

    def dead_reckoning() -> None:
        fuse_step(state, *args, None, None, None, KITTI_LIKE_NOISE, cfg, "numpy")

    return {"node_frame_numpy_fused": _median_time(fused, repeats, "cpu"),
            "node_frame_numpy_dead_reckoning": _median_time(dead_reckoning, repeats, "cpu")}


GAIN_SCENARIOS: list[tuple[str, ImuNoise, EkfConfig, float, float]] = [
    # (label, IMU noise, initial covariance, pose-net rotation variance [rad^2], translation [m^2])
    ("original constants, Gamma = 10 (net init)", ORIGINAL_NOISE, EkfConfig(), 10.0, 10.0),
    ("original constants, Gamma = 1e-2 (lower bound)", ORIGINAL_NOISE, EkfConfig(), 1e-2, 1e-2),
    ("original constants, net 0.1 deg / 2 cm", ORIGINAL_NOISE, EkfConfig(), (1.75e-3) ** 2, 0.02**2),
    ("RT3003 noise, v std 0.1 m/s, net 0.1 deg / 2 cm", KITTI_LIKE_NOISE, EkfConfig(var_vel=1e-2),
     (1.75e-3) ** 2, 0.02**2),
    ("RT3003 noise, v std 0.5 m/s (v-net), net 0.1 deg / 5 cm", KITTI_LIKE_NOISE, EkfConfig(var_vel=0.25),
     (1.75e-3) ** 2, 0.05**2),
]


def gain_statistics(samples: int = 11, batch: int = 64) -> list[dict[str, Any]]:
    """Median / min / max gain and prior standard deviations for each scenario (float64, CPU)."""
    rows = []
    iv = make_intervals(batch, samples, torch.float64, "cpu", seed=1)
    for label, noise, config, var_rot, var_pos in GAIN_SCENARIOS:
        r = fuse_interval(iv, noise=noise, config=config, **_inputs(batch, torch.float64, "cpu", var_rot, var_pos))
        prior_std = torch.diagonal(r.cov_pose_prior, dim1=-2, dim2=-1).sqrt().median(0).values
        # Split the measurement-space gain H K = C (C + Gamma)^-1 into its rotation/translation blocks.
        C = r.cov_pose_prior
        HK = torch.linalg.solve(C + _inputs(batch, torch.float64, "cpu", var_rot, var_pos)["meas_cov"], C).mT
        rows.append({
            "scenario": label,
            "gain_rot_median": float(torch.linalg.matrix_norm(HK[:, :3, :3]).median() / 3**0.5),
            "gain_trans_median": float(torch.linalg.matrix_norm(HK[:, 3:, 3:]).median() / 3**0.5),
            "gain_median": float(r.gain_norm.median()),
            "gain_min": float(r.gain_norm.min()),
            "gain_max": float(r.gain_norm.max()),
            "prior_std_rot_rad": float(prior_std[:3].mean()),
            "prior_std_pos_m": float(prior_std[3:].mean()),
            "meas_std_rot_rad": var_rot**0.5,
            "meas_std_pos_m": var_pos**0.5,
        })
    return rows




def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--samples", type=int, default=11, help="IMU samples per interval (incl. both ends)")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    parser.add_argument("--out", type=Path, default=Path("out/bench/ekf.json"))
    args = parser.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available; use --device cpu")
    timing = bench_ekf_step(args)
    gains = gain_statistics(args.samples)
    report = {
        "machine": platform.machine(),
        "torch": torch.__version__,
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "ekf_step": timing,
        "gains": gains,
    }
    print(f"EKF interval step, {args.samples} IMU samples, device {args.device}, load average "
          f"{report['load_average_1min']:.1f} on {report['cpu_count']} cores (median of {args.repeats})")
    print(f"{'what':<34}{'time [ms]':>11}{'per interval [ms]':>19}{'vs B=1 same cfg':>17}")
    for key, secs in timing.items():
        if not isinstance(secs, float):
            continue
        batch = 8 if "_B8_" in key else 1
        ref = timing.get(key.replace("_B8_", "_B1_"), secs) if key.startswith("fuse_B") else secs
        print(f"{key:<34}{secs * 1e3:>11.3f}{secs / batch * 1e3:>19.3f}{secs / ref:>16.2f}x")
    print()
    print(f"{'gain scenario':<58}{'gain':>9}{'rot':>9}{'trans':>9}{'prior rot/pos std':>22}")
    for row in gains:
        print(f"{row['scenario']:<58}{row['gain_median']:>9.2e}{row['gain_rot_median']:>9.1e}"
              f"{row['gain_trans_median']:>9.1e}"
              f"{row['prior_std_rot_rad']:>11.1e} rad {row['prior_std_pos_m']:>7.1e} m")
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
