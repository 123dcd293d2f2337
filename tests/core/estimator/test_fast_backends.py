"""fast_backends: each candidate path gives the fp32 depth and pose (issue #9 depth budget)."""

from __future__ import annotations

import importlib.util

import pytest
import torch

from dynadepth_core.estimator.errors import EstimatorError
from dynadepth_core.estimator.fast_backends import bf16_weights_model, make_backend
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
    heads = [mod for name, mod in m.named_modules() if type(mod).__name__ == "_Fp32Head"]
    assert len(heads) == 4  # two disparity scales of the cpu preset + the pose and shared v/g regressions
    for head in heads:
        assert all(p.dtype == torch.float32 for p in head.parameters())
    # the head weights are the fp32 originals, never rounded through bf16
    orig = model.depth_decoder.dispconvs["0"].bias
    assert torch.equal(m.depth_decoder.dispconvs["0"].conv.bias, orig)
    assert m.depth_encoder.conv1.weight.dtype == torch.bfloat16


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
