"""A focal-normalised depth net (``ModelConfig.focal_ref_over_width``) through the Estimator: metric depth
follows the camera's fx / W on every backend, from the K that comes with each image."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dynadepth_core.estimator import Estimator, EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorError
from dynadepth_core.estimator.inference import ModelRunner
from dynadepth_core.nets import ModelConfig, build_model
from dynadepth_core.training.checkpoint import save_checkpoint


def _checkpoint(tmp_path: Path, focal_ref: float) -> Path:
    torch.manual_seed(0)
    cfg = ModelConfig(encoder_width=0.125, pose_encoder_width=0.125, decoder_width=0.25, height=64, width=128,
                      scales=(0,), vg_net="shared", focal_ref_over_width=focal_ref)
    path = tmp_path / f"focal_{focal_ref}.pt"
    save_checkpoint(path, build_model(cfg).eval(), {}, {"step": 1})
    return path


def _depth(ckpt: Path, fx: float, backend: str = "eager") -> np.ndarray:
    img = (np.random.default_rng(0).random((48, 128, 3)) * 255).astype(np.uint8)
    K = np.array([[fx, 0, 64], [0, fx, 24], [0, 0, 1]])
    est = Estimator(EstimatorConfig(checkpoint=str(ckpt), device="cpu", precision="fp32", backend=backend,
                                    input_size=(64, 128)))
    out = est.feed_image(10**9, img, K) + est.flush()
    return np.asarray(out[0].depth)


@pytest.mark.parametrize("backend", ["eager", "jit"])
def test_depth_follows_fx_over_width(tmp_path: Path, backend: str) -> None:
    focal, plain = _checkpoint(tmp_path, 0.5), _checkpoint(tmp_path, 0.0)
    ref = _depth(plain, 64.0, backend)  # same weights, no normalisation
    np.testing.assert_allclose(_depth(focal, 64.0, backend), ref, rtol=1e-4)  # fx/W = the reference 0.5
    np.testing.assert_allclose(_depth(focal, 96.0, backend), ref * 1.5, rtol=1e-4)  # a narrower lens: farther
    np.testing.assert_allclose(_depth(plain, 96.0, backend), ref, rtol=1e-4)  # the original model ignores K


def test_runner_refuses_depth_without_the_focal_length(tmp_path: Path) -> None:
    from dynadepth_core.training.checkpoint import load_model

    model, _, _ = load_model(_checkpoint(tmp_path, 0.5), "cpu")
    runner = ModelRunner(model, (64, 128), torch.device("cpu"), torch.float32)
    img = runner.preprocess(np.zeros((64, 128, 3), np.uint8))
    with pytest.raises(EstimatorError, match=r"focal-normalised.*fx / width"):
        runner.depth(img)
    assert runner.depth(img, 0.25).shape == (1, 1, 64, 128)


def test_a_strided_model_warns_against_pose_net_translations(tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(encoder_width=0.125, pose_encoder_width=0.125, decoder_width=0.25, height=64, width=128,
                      scales=(0,), vg_net="shared")
    path = tmp_path / "strided.pt"
    save_checkpoint(path, build_model(cfg).eval(), {"data": {"frame_stride": 3}}, {"step": 1})
    base = {"checkpoint": str(path), "device": "cpu", "precision": "fp32", "input_size": (64, 128)}
    with pytest.warns(UserWarning, match=r"3 frames apart.*visual_translation: tracks"):
        Estimator(EstimatorConfig(**base, visual_translation="pose_net"))  # type: ignore[arg-type]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Estimator(EstimatorConfig(**base))  # type: ignore[arg-type]  # tracks: nothing to say
