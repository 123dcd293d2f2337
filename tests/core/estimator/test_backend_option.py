"""`EstimatorConfig.backend='jit'` (TorchScript freeze; bf16 weights, fp32 heads) through the whole Estimator."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.estimator import Estimator, EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorError

K = np.array([[100.0, 0, 64], [0, 100.0, 24], [0, 0, 1]])


def _run(backend: str, precision: str) -> list:
    img = (np.random.default_rng(0).random((48, 128, 3)) * 255).astype(np.uint8)
    est = Estimator(EstimatorConfig(checkpoint="random", device="cpu", precision=precision, backend=backend,
                                    input_size=(64, 128), random_preset="cpu"))
    out = []
    for k in range(3):
        out += est.feed_image(10**9 + k * 10**8, img, K)
    return out + est.flush()


def test_jit_bf16_matches_eager_fp32() -> None:
    ref, fast = _run("eager", "fp32"), _run("jit", "bf16")
    assert len(ref) == len(fast) == 3
    for a, b in zip(ref, fast):
        rel = np.nanmean(np.abs(a.depth - b.depth) / a.depth)
        assert rel < 2e-3, rel  # issue #9: metric AbsRel must move by < 0.005
        np.testing.assert_allclose(b.T_ck_ck1, a.T_ck_ck1, atol=1e-3)


def test_unknown_backend_is_refused() -> None:
    with pytest.raises((EstimatorError, ValueError), match="backend"):
        EstimatorConfig.from_dict({"backend": "tensorrt"})
