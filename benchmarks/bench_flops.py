"""Benchmark: FLOPs per frame of the depth + pose nets vs the CPU's measured matmul/conv throughput.

Usage: ``.venv/bin/python -m benchmarks.bench_flops [--presets paper cpu] [--threads N]
[--device cpu|cuda] [--repeats 5] [--out out/bench/flops.json]``

Three sections, one run:

1. ``flops``: per preset (paper 640x192 ResNet-18, cpu 320x96 half-width), FLOPs of one frame's
   network work as the estimator runs it (depth net on frame k+1, pose net on (k, k+1); the
   velocity/gravity nets run only on the first pair after a (re)start and are listed apart),
   counted with ``torch.utils.flop_counter.FlopCounterMode`` (1 multiply-add = 2 FLOPs; convs,
   matmuls; elementwise ops are not counted), split per top-level module.
2. ``throughput``: measured GFLOP/s of a large matmul (2048^3) and of two ResNet-like 3x3
   convolutions (64 ch at 96x320, 256 ch at 24x80), fp32 vs bf16 (bf16: channels_last, oneDNN
   uses AMX / avx512_bf16 where the CPU has them), with the torch thread count used.
3. ``nets``: the measured time of the same per-frame forward (eager fp32 contiguous vs bf16
   autocast + channels_last) and the GFLOP/s it reaches, so ``achieved / conv throughput`` says
   how far the nets are from the hardware limit and ``flops / conv throughput`` is the floor in ms.

Timings are the best of ``--repeats`` (the machine is shared; the best run is the least disturbed)
and the 1-minute load average is recorded. ``--device cuda`` runs the same on a GPU (fp16 instead
of bf16); not measured on the 2-core development machine (no GPU). Writes JSON atomically.
"""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.common import call_times
from dynadepth_core.files import write_json_atomic
from dynadepth_core.nets import DynaDepthModel, build_model, preset_config


def best_of(fn: Callable[[], object], repeats: int, device: torch.device) -> float:
    """Best wall time [s] of ``repeats`` calls after one warm-up call."""
    return min(call_times(fn, repeats, device, warmup=True))


@contextmanager
def precision_context(device: torch.device, low: bool) -> Iterator[None]:
    """Autocast to bf16 (CPU) / fp16 (CUDA) when ``low``, else plain fp32; always no-grad."""
    with torch.inference_mode():
        if low:
            dtype = torch.bfloat16 if device.type == "cpu" else torch.float16
            with torch.autocast(device.type, dtype=dtype):
                yield
        else:
            yield


def frame_fn(model: DynaDepthModel, img: torch.Tensor) -> Callable[[], object]:
    """The per-frame network work of the estimator: depth of frame k+1 and pose of (k, k+1)."""

    def run() -> object:
        return model.depth_net(img), model.pose_with_vg(img, img)

    return run


def count_flops(fn: Callable[[], object]) -> tuple[int, dict[str, int]]:
    """Total FLOPs of ``fn()`` and per top-level module (``DynaDepthModel.<child>``)."""
    counter = FlopCounterMode(display=False, depth=2)
    with torch.inference_mode(), counter:
        fn()
    per_module: dict[str, int] = {}
    for name, ops in counter.get_flop_counts().items():
        parts = name.split(".")
        if len(parts) == 2:  # "DynaDepthModel.depth_encoder"
            per_module[parts[1]] = per_module.get(parts[1], 0) + int(sum(ops.values()))
    return int(counter.get_total_flops()), per_module


def bench_flops(presets: list[str]) -> dict[str, Any]:
    """FLOPs per frame for each preset (CPU, fp32 graph: the count does not depend on precision)."""
    out: dict[str, Any] = {}
    for name in presets:
        cfg = preset_config(name)
        model = build_model(cfg).eval()
        img = torch.rand(1, 3, cfg.height, cfg.width)
        total, per_module = count_flops(frame_fn(model, img))
        depth, _ = count_flops(partial(model.depth_net, img))
        vg = 0
        if cfg.vg_net == "separate":
            vg, _ = count_flops(partial(model.velocity_gravity, img, img))
        out[name] = {
            "size": [cfg.height, cfg.width],
            "params_M": sum(p.numel() for p in model.parameters()) / 1e6,
            "gflops_per_frame": total / 1e9,
            "gflops_depth_net": depth / 1e9,
            "gflops_pose_net": (total - depth) / 1e9,
            "gflops_vg_nets_first_pair_only": vg / 1e9,
            "gflops_per_module": {k: v / 1e9 for k, v in per_module.items()},
        }
    return out


def bench_throughput(device: torch.device, repeats: int) -> dict[str, Any]:
    """Measured GFLOP/s of matmul and 3x3 conv, fp32 vs low precision (bf16 CPU / fp16 CUDA)."""
    low = torch.bfloat16 if device.type == "cpu" else torch.float16
    rows: dict[str, Any] = {}
    n = 2048
    for label, dtype in (("fp32", torch.float32), ("low", low)):
        a = torch.randn(n, n, device=device).to(dtype)
        b = torch.randn(n, n, device=device).to(dtype)
        t = best_of(partial(torch.matmul, a, b), repeats, device)
        rows[f"matmul_{n}_{label}_gflops"] = 2 * n**3 / t / 1e9
    convs = {"conv3x3_64ch_96x320": (64, 96, 320), "conv3x3_256ch_24x80": (256, 24, 80)}
    for cname, (ch, h, w) in convs.items():
        flops = 2 * ch * ch * 9 * h * w
        for label, low_p in (("fp32", False), ("low", True)):
            conv = nn.Conv2d(ch, ch, 3, padding=1, bias=False).to(device).eval()
            x = torch.randn(1, ch, h, w, device=device)
            if low_p:
                conv.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
                x = x.to(memory_format=torch.channels_last)

            def run(conv: nn.Module = conv, x: torch.Tensor = x, low_p: bool = low_p) -> object:
                with precision_context(device, low_p):
                    return conv(x)

            rows[f"{cname}_{label}_gflops"] = flops / best_of(run, repeats, device) / 1e9
    rows["low_precision_dtype"] = str(low).replace("torch.", "")
    return rows


def bench_nets(presets: list[str], flops: dict[str, Any], device: torch.device, repeats: int) -> dict[str, Any]:
    """Per-frame forward time fp32 eager vs bf16/fp16 + channels_last and the GFLOP/s reached."""
    out: dict[str, Any] = {}
    for name in presets:
        cfg = preset_config(name)
        gflop = flops[name]["gflops_per_frame"]
        row: dict[str, Any] = {}
        for label, low in (("fp32", False), ("low", True)):
            model = build_model(cfg).eval().to(device)
            img = torch.rand(1, 3, cfg.height, cfg.width, device=device)
            if low:
                model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
                img = img.contiguous(memory_format=torch.channels_last)
            fn = frame_fn(model, img)

            def run(fn: Callable[[], object] = fn, low: bool = low) -> object:
                with precision_context(device, low):
                    return fn()

            t = best_of(run, repeats, device)
            row[f"{label}_ms"] = t * 1e3
            row[f"{label}_gflops_achieved"] = gflop / t
        row["speedup_low_over_fp32"] = row["fp32_ms"] / row["low_ms"]
        out[name] = row
    return out




def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--presets", nargs="+", default=["paper", "cpu"], choices=["paper", "cpu"])
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-timing", action="store_true", help="only count FLOPs")
    parser.add_argument("--out", type=Path, default=Path("out/bench/flops.json"))
    args = parser.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available; use --device cpu")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    report: dict[str, Any] = {
        "benchmark": "flops",
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(), "torch": torch.__version__,
                    "threads": torch.get_num_threads(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                    "device": args.device,
                    "cuda": torch.cuda.get_device_name() if args.device == "cuda" else None},
        "load_average_1min_start": os.getloadavg()[0],
    }
    report["flops"] = bench_flops(args.presets)
    print(f"{'preset':<8}{'size':>10}{'params M':>10}{'GFLOP/frame':>13}{'depth':>8}{'pose':>8}{'vg (1st)':>10}")
    for name, r in report["flops"].items():
        print(f"{name:<8}{r['size'][1]:>6}x{r['size'][0]:<3}{r['params_M']:>10.2f}{r['gflops_per_frame']:>13.2f}"
              f"{r['gflops_depth_net']:>8.2f}{r['gflops_pose_net']:>8.2f}{r['gflops_vg_nets_first_pair_only']:>10.2f}")
    if not args.skip_timing:
        thr = report["throughput"] = bench_throughput(device, args.repeats)
        low = thr["low_precision_dtype"]
        print(f"\nthroughput [GFLOP/s], {report['machine']['threads']} threads, load {os.getloadavg()[0]:.1f}")
        print(f"{'kernel':<26}{'fp32':>10}{low:>10}{'ratio':>8}")
        for kernel in ("matmul_2048", "conv3x3_64ch_96x320", "conv3x3_256ch_24x80"):
            a, b = thr[f"{kernel}_fp32_gflops"], thr[f"{kernel}_low_gflops"]
            print(f"{kernel:<26}{a:>10.1f}{b:>10.1f}{b / a:>8.2f}")
        nets = report["nets"] = bench_nets(args.presets, report["flops"], device, args.repeats)
        conv_fp32 = max(thr["conv3x3_64ch_96x320_fp32_gflops"], thr["conv3x3_256ch_24x80_fp32_gflops"])
        conv_low = max(thr["conv3x3_64ch_96x320_low_gflops"], thr["conv3x3_256ch_24x80_low_gflops"])
        print(f"\n{'preset':<8}{'fp32 ms':>9}{'GFLOP/s':>9}{'floor ms':>10}{low + ' ms':>9}{'GFLOP/s':>9}"
              f"{'floor ms':>10}{'speed-up':>10}")
        for name, r in nets.items():
            gflop = report["flops"][name]["gflops_per_frame"]
            r["floor_fp32_ms"] = gflop / conv_fp32 * 1e3
            r["floor_low_ms"] = gflop / conv_low * 1e3
            r["fraction_of_conv_throughput_fp32"] = r["fp32_gflops_achieved"] / conv_fp32
            r["fraction_of_conv_throughput_low"] = r["low_gflops_achieved"] / conv_low
            print(f"{name:<8}{r['fp32_ms']:>9.1f}{r['fp32_gflops_achieved']:>9.1f}{r['floor_fp32_ms']:>10.1f}"
                  f"{r['low_ms']:>9.1f}{r['low_gflops_achieved']:>9.1f}{r['floor_low_ms']:>10.1f}"
                  f"{r['speedup_low_over_fp32']:>10.2f}")
        print("floor = FLOPs per frame / best measured 3x3 conv throughput of that precision")
    report["load_average_1min_end"] = os.getloadavg()[0]
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
