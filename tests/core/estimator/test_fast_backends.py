"""fast_backends: each candidate path gives the fp32 depth and pose (issue #9 depth budget)."""

from __future__ import annotations

import importlib.util
import io

import pytest
import torch

from dynadepth_core.estimator.errors import EstimatorError
from dynadepth_core.estimator.fast_backends import (
    FP32_HEAD,
    Fp32Conv2d,
    bf16_weights_model,
    keep_heads_fp32,
    make_backend,
)
from dynadepth_core.nets import build_model, preset_config

SIZE = (64, 96)  # small input: the nets are fully convolutional


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    torch.manual_seed(0)
    return build_model(preset_config("cpu")).eval()


@pytest.fixture(scope="module")
def images() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return torch.rand(1, 3, *SIZE, generator=g), torch.rand(1, 3, *SIZE, generator=g)


def _run(name: str, model, images):  # type: ignore[no-untyped-def]
    depth_fn, pose_fn = make_backend(name, model, SIZE)
    a, b = images
    return depth_fn(b).float(), [t.float() for t in pose_fn(a, b)]


def test_bf16_weights_keeps_heads_fp32(model) -> None:  # type: ignore[no-untyped-def]
    m = bf16_weights_model(model)
    heads = [mod for mod in m.modules() if getattr(mod, FP32_HEAD, False)]
    assert len(heads) == 4  # two disparity scales of the cpu preset + the pose and shared v/g regressions
    for head in heads:
        assert isinstance(head, Fp32Conv2d) and all(p.dtype == torch.float32 for p in head.parameters())
    # the head weights are the fp32 originals, never rounded through bf16; parameter names unchanged
    orig = model.depth_decoder.dispconvs["0"].bias
    assert torch.equal(m.depth_decoder.dispconvs["0"].bias, orig)
    assert m.depth_encoder.conv1.weight.dtype == torch.bfloat16
    assert m.state_dict().keys() == model.state_dict().keys()
    assert not isinstance(model.depth_decoder.dispconvs["0"], Fp32Conv2d)  # the original is untouched


def test_marked_heads_run_fp32_under_autocast() -> None:
    torch.manual_seed(0)
    m = build_model(preset_config("cpu")).eval()
    assert keep_heads_fp32(m) == 4 and keep_heads_fp32(m) == 4  # idempotent
    x = torch.rand(1, m.depth_decoder.dispconvs["0"].in_channels, 8, 8)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert m.depth_decoder.dispconvs["0"](x).dtype == torch.float32
        assert torch.nn.Conv2d(x.shape[1], 1, 3)(x).dtype == torch.bfloat16  # an unmarked conv is bf16


def test_a_marker_on_a_non_conv_is_refused() -> None:
    seq = torch.nn.Sequential(torch.nn.ReLU())
    setattr(seq[0], FP32_HEAD, True)
    with pytest.raises(EstimatorError, match="only Conv2d output heads"):
        keep_heads_fp32(seq)


def test_onnx_export_leaves_torch_diag_embed_alone(model) -> None:  # type: ignore[no-untyped-def]
    if importlib.util.find_spec("onnxruntime") is None:
        pytest.skip("onnxruntime not installed")
    real = torch.diag_embed
    make_backend("ort_fp32", model, SIZE)  # exports the pose net, whose covariance uses diag_embed
    assert torch.diag_embed is real

    class Diag(torch.nn.Module):
        def forward(self, v: torch.Tensor) -> torch.Tensor:
            return torch.diag_embed(v)

    # the diag_embed symbolic was registered for that export only: torch's own exporter still has
    # none (torch 2.13 fails inside its registry lookup), so this export fails as it would without us
    with pytest.raises(Exception):  # noqa: B017 (the exporter's internal error type varies)
        torch.onnx.export(Diag(), (torch.rand(1, 3),), io.BytesIO(), opset_version=17, dynamo=False)


@pytest.mark.parametrize("name,depth_tol", [("jit_fp32", 1e-5), ("bf16_weights", 1e-3), ("eager_bf16", 1e-3)])
def test_backend_matches_fp32(model, images, name: str, depth_tol: float) -> None:  # type: ignore[no-untyped-def]
    ref_depth, ref_pose = _run("eager_fp32", model, images)
    depth, pose = _run(name, model, images)
    assert depth.shape == ref_depth.shape == (1, 1, *SIZE)
    rel = ((depth - ref_depth).abs() / ref_depth).mean().item()
    assert rel < depth_tol  # bf16 without fp32 heads would give ~1e-2 (docs/ESTIMATOR.md)
    for got, ref in zip(pose, ref_pose):
        assert got.shape == ref.shape
        assert torch.allclose(got, ref, rtol=5e-2, atol=5e-3)


@pytest.mark.skipif(importlib.util.find_spec("onnxruntime") is None, reason="onnxruntime not installed")
def test_onnxruntime_matches_fp32(model, images) -> None:  # type: ignore[no-untyped-def]
    ref_depth, ref_pose = _run("eager_fp32", model, images)
    depth, pose = _run("ort_fp32", model, images)
    assert ((depth - ref_depth).abs() / ref_depth).mean().item() < 1e-5
    assert torch.allclose(pose[2], ref_pose[2], rtol=1e-4)  # cov built without diag_embed for export


def test_unknown_backend_is_refused(model) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(EstimatorError, match="unknown fast backend 'tensorrt'"):
        make_backend("tensorrt", model, SIZE)
