"""Candidate faster CPU inference paths for the depth + pose nets, and a side-by-side benchmark.

Issue #9 asks whether something beats the estimator's bf16 autocast + channels_last eager path
(``estimator/inference.py``). This module is self-contained (the integrator wires a winner into
``ModelRunner``): each backend turns a ``DynaDepthModel`` into ``depth(img) -> (1, 1, h, w)
float32 metres`` and ``pose(img_a, img_b) -> (phi (1, 3), trans (1, 3), cov (1, 6, 6))`` float32,
taking the runner's float32 ``(1, 3, h, w)`` inputs in [0, 1].

Backends:

* ``eager_fp32`` — the baseline (contiguous NCHW, float32).
* ``eager_bf16`` — what ``precision=bf16`` runs today: ``torch.autocast`` bf16 + channels_last,
  output heads in fp32 (``inference.keep_heads_fp32``). Autocast re-casts every weight to bf16 on
  every frame (its cast cache is cleared when the autocast region exits).
* ``bf16_weights`` — the weights converted to bf16 once (channels_last), no autocast; the same
  output heads kept in fp32 (the disparity logit needs fp32: docs/ESTIMATOR.md).
* ``jit_fp32`` / ``jit_bf16_weights`` — the above traced with ``torch.jit.trace`` and frozen
  (``torch.jit.freeze`` + ``optimize_for_inference``: BatchNorm folded into the convolutions,
  conv + ReLU fused, oneDNN weight prepacking).
* ``ort_fp32`` — ONNX Runtime (``onnxruntime``, CPU execution provider, all graph optimisations).

``python -m dynadepth_core.estimator.fast_backends [--presets paper cpu] [--repeats 5] [--backends ...]
[--threads N] [--parallel] [--isolate] [--out out/bench/fast_backends.json]`` times every backend on the
same inputs, interleaved (background load hits all alike), best of ``--repeats``, and reports the
depth difference to fp32 (mean relative) so that a faster path that changes the depth is visible.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import os
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dynadepth_core.estimator.errors import EstimatorError
from dynadepth_core.estimator.inference import keep_heads_fp32
from dynadepth_core.files import write_json_atomic
from dynadepth_core.nets import DynaDepthModel, build_model, preset_config

__all__ = ["BACKENDS", "FrameFns", "make_backend"]

BACKENDS = ("eager_fp32", "eager_bf16", "bf16_weights", "jit_fp32", "jit_bf16_weights", "ort_fp32")

DepthFn = Callable[[torch.Tensor], torch.Tensor]
PoseFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
FrameFns = tuple[DepthFn, PoseFn]


class _DepthModule(nn.Module):
    """Traceable ``img (1, 3, h, w) -> depth (1, 1, h, w)`` float32 of the finest scale."""

    def __init__(self, model: DynaDepthModel, dtype: torch.dtype) -> None:
        super().__init__()
        self.model = model
        self.dtype = dtype
        self.scale = min(model.cfg.scales)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        disp = self.model.depth_net(img.to(self.dtype))[self.scale]
        return self.model.disp_to_depth(disp.float())


class _PoseModule(nn.Module):
    """Traceable ``(img_a, img_b) -> (phi, trans, cov)`` float32 (``PoseOutput`` unpacked)."""

    def __init__(self, model: DynaDepthModel, dtype: torch.dtype) -> None:
        super().__init__()
        self.model = model
        self.dtype = dtype

    def forward(self, img_a: torch.Tensor, img_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out, _ = self.model.pose_with_vg(img_a.to(self.dtype), img_b.to(self.dtype))
        return out.phi.float(), out.trans.float(), out.cov.float()


class _Fp32Head(nn.Module):
    """An output convolution kept in float32 inside a bf16 model (input upcast)."""

    def __init__(self, conv: nn.Module) -> None:
        super().__init__()
        self.conv = conv.float()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x.float())


def _heads_to_fp32(model: nn.Module, fp32_source: nn.Module) -> int:
    """Replace the disparity and pose-regression output convs of ``model`` by float32 copies of
    those of ``fp32_source`` (same selection as ``inference.keep_heads_fp32``; copied from the
    float32 original so that the weights never go through bf16); returns how many."""
    count = 0
    for name, module in list(model.named_modules()):
        if isinstance(module, nn.ModuleDict) and name.endswith("dispconvs"):
            for key, conv in list(module.items()):
                if isinstance(conv, nn.Conv2d):
                    module[key] = _Fp32Head(copy.deepcopy(fp32_source.get_submodule(f"{name}.{key}")))
                    count += 1
        elif type(module).__name__ == "RegressionDecoder" and isinstance(getattr(module, "conv2", None), nn.Conv2d):
            module.conv2 = _Fp32Head(copy.deepcopy(fp32_source.get_submodule(f"{name}.conv2")))
            count += 1
    return count


def bf16_weights_model(model: DynaDepthModel) -> DynaDepthModel:
    """A copy of ``model`` with bf16 weights (channels_last) and float32 output heads."""
    m = copy.deepcopy(model).eval()
    m.to(dtype=torch.bfloat16, memory_format=torch.channels_last)  # type: ignore[call-overload]
    if _heads_to_fp32(m, model) == 0:
        raise EstimatorError("bf16_weights: found no output heads to keep in float32 (not a DynaDepthModel?)")
    return m


@contextlib.contextmanager
def quiet_graph_build() -> Iterator[None]:
    """Silence the expected warnings of building a graph (``dynadepth --debug`` keeps them).

    Tracing reports every Python-side shape check of our nets as a ``TracerWarning`` (constant for
    the fixed input size a backend is built for), and the ONNX exporter notes that it cannot
    constant-fold strided slices: true, expected, and noise in every run's log. ``--debug`` sets
    ``DYNADEPTH_DEBUG=1`` (cli/main.py) and then everything is shown.
    """
    if os.environ.get("DYNADEPTH_DEBUG"):
        yield
        return
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        warnings.filterwarnings("ignore", category=UserWarning, module=r"torch\.onnx")
        warnings.filterwarnings("ignore", message=r"Constant folding", category=UserWarning)
        # torch 2.13 deprecates jit.trace / the TorchScript exporter (hidden by Python's default filters)
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.(jit|onnx)")
        warnings.filterwarnings("ignore", category=FutureWarning, module=r"torch\.(jit|onnx)")
        yield


def _freeze(module: nn.Module, *example: torch.Tensor) -> torch.jit.ScriptModule:
    with torch.inference_mode(False), torch.no_grad(), quiet_graph_build():
        traced = torch.jit.trace(module.eval(), example, check_trace=False)
        return torch.jit.optimize_for_inference(torch.jit.freeze(traced))


def _diag_embed_as_product(v: torch.Tensor) -> torch.Tensor:
    """``torch.diag_embed(v)`` for ``v (..., n)`` written with ops the ONNX exporter knows."""
    return v[..., None] * torch.eye(v.shape[-1], dtype=v.dtype, device=v.device)


def _ort_session(module: nn.Module, example: tuple[torch.Tensor, ...], names: list[str]) -> Any:
    try:
        import onnxruntime as ort  # type: ignore[import-untyped]
    except ImportError as err:
        raise EstimatorError(
            "ort_fp32 needs onnxruntime: .venv/bin/pip install onnxruntime==1.31.1 onnx==1.23.2"
        ) from err
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "net.onnx"
        real_diag_embed = torch.diag_embed
        # aten::diag_embed has no ONNX export (the pose covariance): the same matrix as a product.
        torch.diag_embed = _diag_embed_as_product  # type: ignore[assignment]
        try:
            with torch.no_grad(), quiet_graph_build():
                torch.onnx.export(module.eval(), example, str(path), input_names=names, opset_version=17, dynamo=False)
        finally:
            torch.diag_embed = real_diag_embed
        opts = ort.SessionOptions()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.intra_op_num_threads = torch.get_num_threads()
        # No busy-waiting between runs: ORT's pool spins by default, which steals the cores from
        # everything else in the node (and from the other backends in the benchmark).
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.inter_op_num_threads = 1
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def make_backend(name: str, model: DynaDepthModel, input_size: tuple[int, int]) -> FrameFns:
    """``(depth_fn, pose_fn)`` of backend ``name`` for ``model`` at ``input_size`` (H, W)."""
    if name not in BACKENDS:
        raise EstimatorError(f"unknown fast backend {name!r}; use one of {BACKENDS}")
    h, w = input_size
    ex = torch.rand(1, 3, h, w)
    base = copy.deepcopy(model).eval()
    if name in ("eager_fp32", "jit_fp32", "ort_fp32"):
        depth_m: nn.Module = _DepthModule(base, torch.float32)
        pose_m: nn.Module = _PoseModule(base, torch.float32)
    elif name == "eager_bf16":
        base.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        keep_heads_fp32(base)
        dm, pm = _DepthModule(base, torch.float32), _PoseModule(base, torch.float32)

        def depth_bf16(img: torch.Tensor) -> torch.Tensor:
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                return dm(img.contiguous(memory_format=torch.channels_last))

        def pose_bf16(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                cl = torch.channels_last
                return pm(a.contiguous(memory_format=cl), b.contiguous(memory_format=cl))  # type: ignore[no-any-return]

        return depth_bf16, pose_bf16
    else:  # bf16_weights, jit_bf16_weights
        base = bf16_weights_model(base)
        depth_m, pose_m = _DepthModule(base, torch.bfloat16), _PoseModule(base, torch.bfloat16)
    if name.startswith("jit"):
        depth_m, pose_m = _freeze(depth_m, ex), _freeze(pose_m, ex, ex)
    if name == "ort_fp32":
        sd = _ort_session(depth_m, (ex,), ["img"])
        sp = _ort_session(pose_m, (ex, ex), ["img_a", "img_b"])

        def depth_ort(img: torch.Tensor) -> torch.Tensor:
            return torch.from_numpy(sd.run(None, {"img": img.numpy()})[0])

        def pose_ort(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            phi, trans, cov = sp.run(None, {"img_a": a.numpy(), "img_b": b.numpy()})
            return torch.from_numpy(phi), torch.from_numpy(trans), torch.from_numpy(cov)

        return depth_ort, pose_ort
    cl = name.endswith("bf16_weights")

    def depth_fn(img: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return depth_m(img.contiguous(memory_format=torch.channels_last) if cl else img)

    def pose_fn(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        with torch.inference_mode():
            if cl:
                a, b = a.contiguous(memory_format=torch.channels_last), b.contiguous(memory_format=torch.channels_last)
            return pose_m(a, b)  # type: ignore[no-any-return]

    return depth_fn, pose_fn


def bench(presets: list[str], backends: list[str], repeats: int, parallel: bool = False) -> dict[str, Any]:
    """Per-frame time (depth of frame k+1 + pose of (k, k+1)) of each backend, interleaved.

    ``parallel``: also time each backend with the pose net in a second thread beside the depth net
    (what ``EstimatorConfig.parallel_nets`` does), reported as ``parallel_ms``.
    """
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1) if parallel else None
    out: dict[str, Any] = {}
    for preset in presets:
        cfg = preset_config(preset)
        torch.manual_seed(0)
        model = build_model(cfg).eval()
        size = (cfg.height, cfg.width)
        img_a, img_b = torch.rand(1, 3, *size), torch.rand(1, 3, *size)
        fns: dict[str, FrameFns] = {}
        errors: dict[str, str] = {}
        build_s: dict[str, float] = {}
        for name in backends:
            t = time.perf_counter()
            try:
                fns[name] = make_backend(name, model, size)
                fns[name][0](img_b), fns[name][1](img_a, img_b)  # warm-up (oneDNN primitive creation)
            except Exception as err:  # report and go on: one failing exporter must not hide the others
                errors[name] = f"{type(err).__name__}: {err}"[:300]
                fns.pop(name, None)
            build_s[name] = time.perf_counter() - t
        ref_depth = fns["eager_fp32"][0](img_b) if "eager_fp32" in fns else None
        best = {name: float("inf") for name in fns}
        best_par = dict(best)
        for _ in range(repeats):
            for name, (dfn, pfn) in fns.items():
                t = time.perf_counter()
                dfn(img_b)
                pfn(img_a, img_b)
                best[name] = min(best[name], time.perf_counter() - t)
                if pool is not None:
                    t = time.perf_counter()
                    pose_future = pool.submit(pfn, img_a, img_b)
                    dfn(img_b)
                    pose_future.result()
                    best_par[name] = min(best_par[name], time.perf_counter() - t)
        rows: dict[str, Any] = {}
        for name in fns:
            row: dict[str, Any] = {"ms": best[name] * 1e3, "fps": 1.0 / best[name], "build_s": build_s[name]}
            if pool is not None:
                row["parallel_ms"] = best_par[name] * 1e3
            if ref_depth is not None:
                d = fns[name][0](img_b).float()
                row["depth_mean_rel_diff_vs_fp32"] = float(((d - ref_depth).abs() / ref_depth).mean())
                row["speedup_vs_eager_fp32"] = best["eager_fp32"] / best[name] if "eager_fp32" in best else None
            rows[name] = row
        out[preset] = {"size": list(size), "rows": rows, "errors": errors}
    return out


def _bench_isolated(args: argparse.Namespace) -> dict[str, Any]:
    """Run every (preset, backend) in a fresh process next to its own eager fp32 baseline."""
    import subprocess
    import sys

    res: dict[str, Any] = {}
    for preset in args.presets:
        merged: dict[str, Any] = {"rows": {}, "errors": {}, "isolated": True}
        for name in [b for b in args.backends if b != "eager_fp32"] or ["eager_fp32"]:
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "r.json"
                cmd = [sys.executable, "-m", "dynadepth_core.estimator.fast_backends", "--presets", preset,
                       "--backends", name, "--repeats", str(args.repeats), "--out", str(out)]
                if args.threads:
                    cmd += ["--threads", str(args.threads)]
                if args.parallel:
                    cmd.append("--parallel")
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode != 0 or not out.exists():
                    merged["errors"][name] = proc.stderr[-300:]
                    continue
                r = json.loads(out.read_text())["presets"][preset]
            merged["size"] = r["size"]
            merged["errors"].update(r["errors"])
            if name in r["rows"]:
                merged["rows"][name] = r["rows"][name]
            merged["rows"][f"eager_fp32 (with {name})"] = r["rows"]["eager_fp32"]
        res[preset] = merged
    return res


def main(argv: list[str] | None = None) -> int:
    """CLI: time the backends, print a table, write JSON atomically."""
    parser = argparse.ArgumentParser(description="depth + pose nets per frame: candidate CPU backends side by side")
    parser.add_argument("--presets", nargs="+", default=["paper", "cpu"], choices=["paper", "cpu"])
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=list(BACKENDS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--isolate", action="store_true",
                        help="each backend in its own process (with its own fp32 baseline): one runtime's "
                        "spinning worker threads (OpenMP, ONNX Runtime) then cannot slow down the next")
    parser.add_argument("--parallel", action="store_true",
                        help="also time the pose net in a second thread beside the depth net (parallel_nets)")
    parser.add_argument("--out", type=Path, default=Path("out/bench/fast_backends.json"))
    args = parser.parse_args(argv)
    if "eager_fp32" not in args.backends:
        args.backends.insert(0, "eager_fp32")
    if args.threads:
        torch.set_num_threads(args.threads)
    load0 = os.getloadavg()[0]
    res = _bench_isolated(args) if args.isolate else bench(args.presets, args.backends, args.repeats, args.parallel)
    report = {"benchmark": "fast_backends", "threads": torch.get_num_threads(), "torch": torch.__version__,
              "load_average_1min_start": load0, "load_average_1min_end": os.getloadavg()[0], "presets": res}
    print(f"depth + pose per frame, {report['threads']} threads, load {load0:.1f} -> {os.getloadavg()[0]:.1f}")
    print(f"{'preset':<7}{'backend':<28}{'ms':>9}{'frames/s':>10}{'vs fp32':>9}{'depth rel diff':>16}{'build s':>9}"
          + (f"{'parallel ms':>13}" if args.parallel else ""))
    for preset, r in res.items():
        for name, row in r["rows"].items():
            speedup = row.get("speedup_vs_eager_fp32") or 0.0
            print(f"{preset:<7}{name:<28}{row['ms']:>9.1f}{row['fps']:>10.2f}{speedup:>9.2f}"
                  f"{row.get('depth_mean_rel_diff_vs_fp32', float('nan')):>16.2e}{row['build_s']:>9.1f}"
                  + (f"{row.get('parallel_ms', float('nan')):>13.1f}" if args.parallel else ""))
        for name, err in r["errors"].items():
            print(f"{preset:<7}{name:<28} failed: {err}")
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
