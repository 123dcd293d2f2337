"""Benchmark: per-frame cost of the estimator, split into nets vs IMU/EKF, fp32 vs bf16 (vs fp16).

Usage: ``.venv/bin/python -m benchmarks.bench_estimator [--frames 10] [--warmup 3]
[--presets paper cpu] [--precisions fp32 bf16] [--checkpoint CKPT] [--device cpu|cuda]
[--backend eager|jit|onnxruntime|compile|auto]
[--imu-hz 1000] [--cam-hz 30] [--out out/bench/estimator.json]``

Sections (one run, side by side):
1. ``nets``: the full ``Estimator`` on a synthetic camera + IMU stream, per preset (paper 640x192,
   cpu 320x96) and precision (all precisions fed frame by frame in lockstep, so background load
   affects them alike): mean / p50 / p95 of preprocess, nets, imu_ekf, postprocess and total
   per frame, frames/s, and the speed-up against fp32 eager of the same model in the same run.
   Models are randomly initialised (``checkpoint="random"``: same architecture and FLOPs as a
   trained one) unless ``--checkpoint`` is given.
2. ``imu_ekf``: the IMU/EKF part alone at ``--imu-hz`` with the camera at ``--cam-hz`` (a stub
   model that costs nothing), fed in lockstep: the numpy hot path without GNSS, with 10 Hz GNSS,
   with GNSS and the evaluation baselines (``baselines=True``), and the reference torch filter;
   steady state and the frames while the alignment initialises apart; plus ``feed_imu`` cost per
   sample. Issue #15's budget: well under 5 ms per frame. Beside it ``online_scale`` (imu) alone: the
   cost per frame interval of ``OnlineScale.add`` (its windows solved every 10 frames) on a 6-DoF clip
   whose visual translations are 1.25x too long, and its estimate against the true 0.8.
Writes JSON atomically.
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from threadpoolctl import ThreadpoolController
from torch import nn

from dynadepth_core.estimator import Estimator, EstimatorConfig
from dynadepth_core.estimator.config import WHEELED_VEHICLE
from dynadepth_core.estimator.inference import cpu_has_fast_bf16
from dynadepth_core.files import write_json_atomic
from dynadepth_core.imu import SinusoidTrajectory, imu_from_trajectory, sample_stamps_ns
from dynadepth_core.nets import PoseOutput, preset_config

# FLU body -> optical camera, 5 cm ahead of the IMU.
T_CB = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, -0.05], [0.0, 0.0, 0.0, 1.0]])


def stream(frames: int, cam_hz: float, imu_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frame stamps (F,), IMU stamps (M,), gyro, accel (M, 3) of a car-like drive."""
    t0 = 1_000_000_000
    frame_ns = t0 + np.round(np.arange(frames) * 1e9 / cam_hz).astype(np.int64)
    imu_ns = sample_stamps_ns(t0 - 50_000_000, int(frame_ns[-1]) + 50_000_000, imu_hz)
    s = imu_from_trajectory(SinusoidTrajectory().state((imu_ns - t0) * 1e-9), stamp_offset_ns=t0)
    return frame_ns, s.stamps_ns, s.gyro, s.accel


def gnss_stream(frame_ns: np.ndarray, rate_hz: float = 10.0) -> list[tuple[int, np.ndarray]]:
    """GNSS velocity epochs (stamp ns, v in the level world frame) of :func:`stream`'s drive."""
    t0 = int(frame_ns[0])
    stamps = np.arange(t0 + 20_000_000, int(frame_ns[-1]), int(1e9 / rate_hz), dtype=np.int64)
    v_w = SinusoidTrajectory().state((stamps - t0) * 1e-9).v_w
    return [(int(t), v) for t, v in zip(stamps, v_w)]


def images(n: int, h: int, w: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (h, w + 8 * n, 3), dtype=np.uint8)
    return [np.ascontiguousarray(base[:, 8 * k : 8 * k + w]) for k in range(n)]


def run_streams(ests: list[Estimator], frames: int, cam_hz: float, imu_hz: float,
                hw: tuple[int, int], gnss: bool = False) -> list[list[Any]]:
    """Feed the same stream to several estimators in lockstep (frame by frame, interleaved), so
    that load from other processes hits every configuration alike; returns each one's results.
    ``gnss``: also feed 10 Hz GNSS velocity (the filter then runs its speed updates)."""
    frame_ns, imu_ns, gyro, accel = stream(frames, cam_hz, imu_hz)
    h, w = hw
    K = np.array([[0.58 * w, 0.0, w / 2], [0.0, 1.92 * h, h / 2], [0.0, 0.0, 1.0]])
    imgs = images(frames, h, w)
    epochs = gnss_stream(frame_ns) if gnss else []
    events = sorted([(int(t), 0, i) for i, t in enumerate(imu_ns)] + [(int(t), 1, k) for k, t in enumerate(frame_ns)]
                    + [(t, 2, j) for j, (t, _) in enumerate(epochs)])
    results: list[list[Any]] = [[] for _ in ests]
    for t, kind, i in events:
        for est, out in zip(ests, results):
            if kind == 0:
                est.feed_imu(t, gyro[i], accel[i])
                out += est.poll()
            elif kind == 2:
                est.feed_gnss(t, epochs[i][1])
            else:
                out += est.feed_image(t, imgs[i], K)
    for est, out in zip(ests, results):
        out += est.flush()
    return results


def run_stream(est: Estimator, frames: int, cam_hz: float, imu_hz: float, hw: tuple[int, int]) -> list[Any]:
    return run_streams([est], frames, cam_hz, imu_hz, hw)[0]


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e3
    return {"mean_ms": float(a.mean()), "p50_ms": float(np.percentile(a, 50)), "p95_ms": float(np.percentile(a, 95))}


def bench_nets(args: argparse.Namespace) -> list[dict[str, Any]]:
    rows = []
    for preset in args.presets:
        h, w = preset_config(preset).height, preset_config(preset).width
        precisions = [p for p in args.precisions if p != "fp16" or args.device == "cuda"]
        ests = [
            Estimator(EstimatorConfig(
                checkpoint=args.checkpoint or "random", random_preset=preset, precision=precision,
                device=args.device, T_cb=T_CB, vg_init="static", backend=args.backend,
            ))
            for precision in precisions
        ]
        all_res = run_streams(ests, args.warmup + args.frames, args.cam_hz, args.imu_hz, (h, w))
        base_total = None
        for est, res in zip(ests, all_res):
            res = res[1 + args.warmup :]
            row: dict[str, Any] = {"preset": preset, "size": f"{w}x{h}", "precision": est.precision,
                                   "frames": len(res)}
            for stage in ("preprocess", "nets", "imu_ekf", "postprocess"):
                row[stage] = _stats([r.timing_s[stage] for r in res])
            row["total"] = _stats([sum(r.timing_s.values()) for r in res])
            row["fps"] = 1e3 / row["total"]["mean_ms"]
            if est.precision == "fp32":
                base_total = row["total"]["mean_ms"]
            row["speedup_vs_fp32"] = base_total / row["total"]["mean_ms"] if base_total else None
            rows.append(row)
    return rows


class _FreeModel(nn.Module):
    """Costs nothing: constant depth, a fixed plausible pose with covariance, v/g."""

    def __init__(self) -> None:
        super().__init__()
        self.input_size = (64, 64)
        self.w = nn.Parameter(torch.zeros(1))

    def predict_depth(self, img: torch.Tensor) -> torch.Tensor:
        return torch.full((1, 1, *img.shape[-2:]), 5.0)

    def pose(self, a: torch.Tensor, b: torch.Tensor) -> PoseOutput:
        cov = torch.diag(torch.tensor([1e-4] * 3 + [1e-2] * 3))[None]
        return PoseOutput(torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 0.3]]), cov)

    def velocity_gravity(self, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.tensor([[0.0, 0.0, 10.0]]), torch.tensor([[0.0, -9.81, 0.0]])


def bench_imu_ekf(args: argparse.Namespace) -> dict[str, Any]:
    """The IMU/EKF part per frame, every configuration fed in lockstep on the same stream: the
    numpy hot path without and with GNSS, with the evaluation baselines on (``baselines=True``,
    what ``dynadepth eval`` runs), and the torch reference filter. Frames while the filter
    initialises (the visual-inertial alignment solves) are reported apart from the steady state."""
    out: dict[str, Any] = {"imu_hz": args.imu_hz, "cam_hz": args.cam_hz}
    n = max(args.frames * 3, 30) + int(3.5 * args.cam_hz)  # the default 2-3 s alignment window first
    configs: dict[str, dict[str, Any]] = {
        "numpy": {"ekf_backend": "numpy", "use_gnss": False},
        "numpy_gnss": {"ekf_backend": "numpy"},
        "numpy_gnss_baselines": {"ekf_backend": "numpy", "baselines": True},
        # the wheeled-vehicle profile (config/estimator/wheeled_vehicle.yaml): the no-side-slip constraint and the
        # yaw it considers, with GNSS
        "numpy_gnss_wheeled": {"ekf_backend": "numpy", **WHEELED_VEHICLE},
        "torch": {"ekf_backend": "torch", "use_gnss": False},
    }
    ests = [Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", backend="eager", **extra), model=_FreeModel())
            for extra in configs.values()]
    for name, res in zip(configs, run_streams(ests, n, args.cam_hz, args.imu_hz, (64, 64), gnss=True)):
        res = res[2:]
        init = [r.timing_s["imu_ekf"] for r in res if r.flags.initialising]
        steady = [r.timing_s["imu_ekf"] for r in res if not r.flags.initialising]
        out[name] = _stats(steady) | {"frames": len(steady)}
        out[name]["initialising"] = _stats(init) | {"frames": len(init), "max_ms": 1e3 * max(init, default=0.0)}
    out["ratio_torch_over_numpy"] = out["torch"]["mean_ms"] / out["numpy"]["mean_ms"]
    est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", backend="eager"), model=_FreeModel())
    gyro, accel = np.zeros(3), np.array([0.0, 0.0, 9.81])
    m = 20000
    t = time.perf_counter()
    for i in range(m):
        est.feed_imu(i * 1_000_000, gyro, accel)
    out["feed_imu_us"] = (time.perf_counter() - t) / m * 1e6
    return out


ONLINE_SCALE_NOISE_SIGMA_T = 0.005  # visual translation 1-sigma per interval [m] (tracks on a ~0.1 m step)


def scaled_intervals(
    traj: SinusoidTrajectory, T_cb: np.ndarray, seconds: float, cam_hz: float, imu_hz: float,
    net_over_metric: float, noise: Any, seed: int = 0,
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, int, int, np.ndarray, np.ndarray]]:
    """``OnlineScale.add``'s arguments for each frame interval of ``traj`` (``cam_hz`` frames, an ``imu_hz`` IMU
    with ``noise``): the IMU samples bracketing the interval, its bounds [ns], the camera's ``T_ck_ck1`` with the
    translation ``net_over_metric`` x the true one (a depth net that far off) plus noise, and its covariance."""
    rng = np.random.default_rng(seed)
    t0, n = 1_000_000_000, round(seconds * cam_hz)
    frames = t0 + np.round(np.arange(n + 1) * 1e9 / cam_hz).astype(np.int64)
    imu_ns = sample_stamps_ns(t0 - 50_000_000, int(frames[-1]) + 50_000_000, imu_hz)
    imu = imu_from_trajectory(traj.state((imu_ns - t0) * 1e-9), noise, rng, stamp_offset_ns=t0)
    st = traj.state((frames - t0) * 1e-9)
    T_wc = np.tile(np.eye(4), (n + 1, 1, 1))
    T_wc[:, :3, :3], T_wc[:, :3, 3] = st.R_wb, st.p_wb
    T_wc = T_wc @ np.linalg.inv(T_cb)
    cov = np.diag([1e-6] * 3 + [ONLINE_SCALE_NOISE_SIGMA_T**2] * 3)
    for k in range(n):
        T = np.linalg.inv(T_wc[k]) @ T_wc[k + 1]
        T[:3, 3] = net_over_metric * T[:3, 3] + rng.normal(0, ONLINE_SCALE_NOISE_SIGMA_T, 3)
        sel = (imu.stamps_ns >= frames[k] - 10_000_000) & (imu.stamps_ns <= frames[k + 1] + 10_000_000)
        yield imu.stamps_ns[sel], imu.gyro[sel], imu.accel[sel], int(frames[k]), int(frames[k + 1]), T, cov


HANDHELD_MOTION = dict(v_w0=np.array([0.8, 0.2, 0.0]), amp_p=np.array([0.6, 0.5, 0.3]),
                       freq_p=np.array([0.35, 0.5, 0.45]), amp_r=np.array([0.15, 0.2, 0.3]))
"""A handheld-like 6-DoF ``SinusoidTrajectory`` (walking speed, tens of cm of weave, turning)."""


def bench_online_scale(args: argparse.Namespace, seconds: float = 12.0, net_over_metric: float = 1.25,
                       ) -> dict[str, Any]:
    """``online_scale: imu`` alone (``estimator.online_scale.OnlineScale.add`` per frame interval, its default
    2 s windows solved every 10 frames) on a handheld-like 6-DoF clip whose visual translations are
    ``net_over_metric`` x the true ones: the cost per interval (mean, p95, the solving intervals) and the
    estimate against the true ``1 / net_over_metric``."""
    from dynadepth_core.estimator.online_scale import OnlineScale
    from dynadepth_core.imu import ImuNoise

    noise = ImuNoise(1e-3, 1e-2, 1e-5, 1e-4)
    online = OnlineScale(T_CB, noise)
    blas = ThreadpoolController()
    costs, solved = [], []
    clip = scaled_intervals(SinusoidTrajectory(**HANDHELD_MOTION), T_CB, seconds, args.cam_hz, args.imu_hz,
                            net_over_metric, noise)
    for interval in clip:
        before = online.snapshot()
        t = time.perf_counter()
        with blas.limit(limits=1, user_api="blas"):  # as the estimator calls it (numpy's BLAS on one thread)
            online.add(*interval)
        costs.append(time.perf_counter() - t)
        after = online.snapshot()
        solved.append(sum((after.windows_used, after.windows_rejected, after.windows_ill_conditioned))
                      > sum((before.windows_used, before.windows_rejected, before.windows_ill_conditioned)))
    snap = online.snapshot()
    solving = [c for c, s_ in zip(costs, solved) if s_]
    return _stats(costs) | {"intervals": len(costs), "solves": len(solving),
                            "solving_mean_ms": 1e3 * float(np.mean(solving)) if solving else float("nan"),
                            "estimate": snap.estimate, "truth": 1.0 / net_over_metric, "rel_std": snap.rel_std}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10, help="measured frames per configuration")
    parser.add_argument("--warmup", type=int, default=3, help="frames discarded first (after the first frame)")
    parser.add_argument("--presets", nargs="+", default=["paper", "cpu"], choices=["paper", "cpu"])
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16", "fp16"])
    parser.add_argument("--checkpoint", default=None, help="a trained checkpoint instead of random weights")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--backend", default="eager", choices=["eager", "compile", "jit", "onnxruntime", "auto"],
                        help="torch.compile the nets (the first frames compile; raise --warmup)")
    parser.add_argument("--imu-hz", type=float, default=1000.0)
    parser.add_argument("--cam-hz", type=float, default=30.0)
    parser.add_argument("--skip-nets", action="store_true", help="only the IMU/EKF section")
    parser.add_argument("--out", type=Path, default=Path("out/bench/estimator.json"))
    args = parser.parse_args()

    machine = {"platform": platform.platform(), "processor": platform.processor(), "torch": torch.__version__,
               "threads": torch.get_num_threads(), "cpu_fast_bf16": cpu_has_fast_bf16(),
               "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}
    imu = bench_imu_ekf(args)
    imu["online_scale"] = bench_online_scale(args)
    rows = [] if args.skip_nets else bench_nets(args)
    print(f"machine: {machine}")
    print(f"\nIMU/EKF per frame at {args.imu_hz:.0f} Hz IMU, {args.cam_hz:.0f} Hz camera "
          f"(~{args.imu_hz / args.cam_hz:.0f} samples/frame):")
    labels = {"numpy": "numpy hot path", "numpy_gnss": "numpy + GNSS", "numpy_gnss_baselines":
              "numpy + GNSS + eval baselines", "numpy_gnss_wheeled": "numpy + GNSS, wheeled profile",
              "torch": "torch reference"}
    for key, label in labels.items():
        r, i = imu[key], imu[key]["initialising"]
        print(f"  {label:<30} steady mean {r['mean_ms']:5.2f} ms  p95 {r['p95_ms']:5.2f} ms | while "
              f"initialising ({i['frames']} frames) mean {i['mean_ms']:5.2f} ms  max {i['max_ms']:6.1f} ms")
    print(f"  torch reference / numpy: x{imu['ratio_torch_over_numpy']:.1f}")
    print(f"  feed_imu: {imu['feed_imu_us']:.1f} us/sample")
    o = imu["online_scale"]
    print(f"  online_scale (imu) per interval: mean {o['mean_ms']:5.2f} ms  p95 {o['p95_ms']:5.2f} ms | the "
          f"{o['solves']} solving intervals of {o['intervals']}: mean {o['solving_mean_ms']:5.1f} ms | estimate "
          f"{o['estimate']:.3f} ± {o['rel_std']:.3f} (truth {o['truth']:.3f})")
    if rows:
        print("\nper-frame cost (ms, mean / p95) and speed-up vs fp32 eager of the same preset:")
        print(f"  {'preset':<6} {'size':>8} {'prec':>5} {'nets':>15} {'imu_ekf':>13} {'pre+post':>9} "
              f"{'total':>15} {'fps':>6} {'x fp32':>7}")
        for r in rows:
            pp = r["preprocess"]["mean_ms"] + r["postprocess"]["mean_ms"]
            print(f"  {r['preset']:<6} {r['size']:>8} {r['precision']:>5} "
                  f"{r['nets']['mean_ms']:7.1f} / {r['nets']['p95_ms']:5.1f} "
                  f"{r['imu_ekf']['mean_ms']:5.2f} / {r['imu_ekf']['p95_ms']:5.2f} {pp:9.2f} "
                  f"{r['total']['mean_ms']:7.1f} / {r['total']['p95_ms']:5.1f} {r['fps']:6.1f} "
                  f"{r['speedup_vs_fp32'] or float('nan'):7.2f}")
    run_args = vars(args) | {"out": str(args.out)}
    write_json_atomic(args.out, {"machine": machine, "imu_ekf": imu, "nets": rows, "args": run_args})
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
