"""The CPU inference backends of the estimator (library code) and the float32 output heads.

``ModelRunner`` (``estimator/inference.py``) builds its ``jit`` and ``onnxruntime`` paths here; the
timing command line is ``benchmarks/bench_backends.py``. Each backend turns a ``DynaDepthModel`` into
``depth(img) -> (1, 1, h, w) float32 metres`` and ``pose(img_a, img_b) -> (phi (1, 3), trans (1, 3),
cov (1, 6, 6))`` float32, taking float32 ``(1, 3, h, w)`` inputs in [0, 1].

Backends:

* ``eager_fp32`` — the baseline (contiguous NCHW, float32).
* ``eager_bf16`` — ``precision=bf16`` with backend eager: ``torch.autocast`` bf16 + channels_last,
  output heads in fp32. Autocast re-casts every weight to bf16 on every frame (its cast cache is
  cleared when the autocast region exits).
* ``bf16_weights`` — the weights converted to bf16 once (channels_last), no autocast; the same
  output heads kept in fp32 (the disparity logit needs fp32: docs/ESTIMATOR.md).
* ``jit_fp32`` / ``jit_bf16_weights`` — the above traced with ``torch.jit.trace`` and frozen
  (``torch.jit.freeze`` + ``optimize_for_inference``: BatchNorm folded into the convolutions,
  conv + ReLU fused, oneDNN weight prepacking).
* ``ort_fp32`` — ONNX Runtime (``onnxruntime``, CPU execution provider, all graph optimisations).

Float32 output heads, one mechanism for every path: a head is a ``Conv2d`` carrying the marker
attribute :data:`FP32_HEAD` (:func:`mark_output_heads` sets it on a ``DynaDepthModel``'s disparity
and regression output convolutions); :func:`keep_heads_fp32` turns every marked module into an
:class:`Fp32Conv2d` (float32 weights, autocast off, input upcast) — in place for eager autocast,
on the bf16 copy (weights copied from the float32 original) for ``bf16_weights``.
"""

from __future__ import annotations

import contextlib
import copy
import os
import tempfile
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dynadepth_core.estimator.errors import EstimatorError
from dynadepth_core.nets import DynaDepthModel

__all__ = [
    "BACKENDS",
    "FP32_HEAD",
    "Fp32Conv2d",
    "FrameFns",
    "bf16_weights_model",
    "keep_heads_fp32",
    "make_backend",
    "mark_output_heads",
    "quiet_graph_build",
]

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


FP32_HEAD = "dynadepth_fp32_head"
"""Marker attribute (True) of an output convolution that must run in float32 under bf16/fp16."""


class Fp32Conv2d(nn.Conv2d):
    """A ``Conv2d`` output head that runs in float32 inside any autocast region (its input is upcast).

    The disparity head feeds a sigmoid whose logit sits around -4.6 for a 10 m depth: bf16's 8-bit
    mantissa rounds that logit by ~0.02, i.e. ~2 % of depth (issue #9 allows an AbsRel change of
    0.005). The same holds for the pose net's 0.01-scaled regression outputs (translation and
    log-variances). These heads are single convolutions (1 output channel at full resolution, or
    1x1 on a small map): float32 costs well under 1 % of the frame.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(device_type=x.device.type, enabled=False):
            return super().forward(x.float())


def mark_output_heads(model: DynaDepthModel) -> int:
    """Set :data:`FP32_HEAD` on the disparity convolutions and the pose / v-g regression output
    convolutions of ``model``; returns how many."""
    heads: list[nn.Module] = list(model.depth_decoder.dispconvs.values())
    decoders = [model.pose_net.decoder, model.pose_net.vg_decoder]
    decoders += [net.decoder for net in (model.velocity_net, model.gravity_net) if net is not None]
    heads += [dec.conv2 for dec in decoders if dec is not None]
    for head in heads:
        setattr(head, FP32_HEAD, True)
    return len(heads)


def keep_heads_fp32(model: nn.Module, fp32_source: nn.Module | None = None) -> int:
    """Make every module of ``model`` marked :data:`FP32_HEAD` an :class:`Fp32Conv2d`; returns how many.

    A ``DynaDepthModel`` is marked first (:func:`mark_output_heads`). ``fp32_source``: the float32
    original of a converted copy; the heads' weights are copied from it, so that they never go
    through bf16. Parameter names (the state dict) do not change. Idempotent.
    """
    if isinstance(model, DynaDepthModel):
        mark_output_heads(model)
    count = 0
    for name, module in model.named_modules():
        if not getattr(module, FP32_HEAD, False):
            continue
        if not isinstance(module, nn.Conv2d):
            raise EstimatorError(
                f"{name}: only Conv2d output heads can be kept in float32, got {type(module).__name__}"
            )
        module.__class__ = Fp32Conv2d
        module.float()
        if fp32_source is not None:
            module.load_state_dict(fp32_source.get_submodule(name).state_dict())
        count += 1
    return count


def bf16_weights_model(model: DynaDepthModel) -> DynaDepthModel:
    """A copy of ``model`` with bf16 weights (channels_last) and float32 output heads."""
    m = copy.deepcopy(model).eval()
    m.to(dtype=torch.bfloat16, memory_format=torch.channels_last)  # type: ignore[call-overload]
    if keep_heads_fp32(m, fp32_source=model) == 0:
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


def _onnx_diag_embed(g: Any, v: Any, offset: Any, dim1: Any, dim2: Any) -> Any:
    """ONNX symbolic of ``aten::diag_embed`` (none in torch's exporter; the pose covariance uses it):
    ``diag_embed(v) = v[..., None] * I_n`` for the default offset 0 and the last two dimensions."""
    from torch.onnx import symbolic_helper

    n = symbolic_helper._get_tensor_sizes(v)[-1]
    args = [symbolic_helper._maybe_get_const(a, "i") for a in (offset, dim1, dim2)]
    if not isinstance(n, int) or args != [0, -2, -1]:
        return symbolic_helper._unimplemented("diag_embed", "only offset 0 into the last two dims, static size", v)
    col = g.op("Unsqueeze", v, g.op("Constant", value_t=torch.tensor([-1])))
    return g.op("Mul", col, g.op("Constant", value_t=torch.eye(n)))


ONNX_OPSET = 17


@contextlib.contextmanager
def _onnx_symbolics() -> Iterator[None]:
    """The exporter's registry knows ``aten::diag_embed`` for the duration of one export only."""
    torch.onnx.register_custom_op_symbolic("aten::diag_embed", _onnx_diag_embed, ONNX_OPSET)
    try:
        yield
    finally:
        torch.onnx.unregister_custom_op_symbolic("aten::diag_embed", ONNX_OPSET)


def _ort_session(module: nn.Module, example: tuple[torch.Tensor, ...], names: list[str]) -> Any:
    try:
        import onnxruntime as ort  # type: ignore[import-untyped]
    except ImportError as err:
        raise EstimatorError(
            "ort_fp32 needs onnxruntime: .venv/bin/pip install onnxruntime==1.31.1 onnx==1.23.2"
        ) from err
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "net.onnx"
        with torch.no_grad(), quiet_graph_build(), _onnx_symbolics():
            torch.onnx.export(
                module.eval(), example, str(path), input_names=names, opset_version=ONNX_OPSET, dynamo=False
            )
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
