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


def test_auto_backend_is_jit_for_bf16_onnxruntime_for_fp32_and_falls_back_to_eager(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from dynadepth_core.estimator import fast_backends

    cfg = {"checkpoint": "random", "device": "cpu", "input_size": (64, 128), "random_preset": "cpu"}
    est = Estimator(EstimatorConfig(**cfg, precision="bf16"))  # backend auto is the default
    assert (est.runner.backend, est.runner.backend_note) == ("jit", "auto -> jit")
    est = Estimator(EstimatorConfig(**cfg, precision="fp32"))
    assert (est.runner.backend, est.runner.backend_note) == ("onnxruntime", "auto -> onnxruntime")

    def broken(*_args: object, **_kw: object) -> None:
        raise RuntimeError("tracing failed on purpose")

    monkeypatch.setattr(fast_backends, "make_backend", broken)
    est = Estimator(EstimatorConfig(**cfg, precision="fp32"))  # auto: falls back to eager and says why
    assert est.runner.backend == "eager"
    assert est.runner.backend_note.startswith("auto -> eager (onnxruntime failed: RuntimeError: tracing failed")
    assert len(est.feed_image(10**9, np.zeros((48, 128, 3), np.uint8), K)) == 1
    with pytest.raises(EstimatorError, match=r"backend 'jit' could not be built.*use backend 'eager'"):
        Estimator(EstimatorConfig(**cfg, precision="fp32", backend="jit"))  # explicit: an error naming the fix


def test_parallel_nets_give_the_same_results_and_run_the_pose_net_beside_the_depth_net(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import threading

    from dynadepth_core.estimator.inference import ModelRunner

    pose_threads: list[str] = []
    real_pose = ModelRunner.pose

    def recording_pose(self: ModelRunner, *args: object, **kw: object) -> object:
        pose_threads.append(threading.current_thread().name)
        return real_pose(self, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(ModelRunner, "pose", recording_pose)
    img = (np.random.default_rng(3).random((48, 128, 3)) * 255).astype(np.uint8)
    outs = {}
    for mode in ("serial", "parallel"):
        est = Estimator(EstimatorConfig(checkpoint="random", device="cpu", precision="fp32", backend="eager",
                                        parallel_nets=mode, input_size=(64, 128), random_preset="cpu"))
        assert est.runner.parallel == (mode == "parallel")
        pose_threads.clear()
        outs[mode] = [r for k in range(4) for r in est.feed_image(10**9 + k * 10**8, img, K)]
        assert len(pose_threads) == 3  # one per pair
        assert all(name.startswith("pose_net") for name in pose_threads) == (mode == "parallel")
    for a, b in zip(outs["serial"], outs["parallel"], strict=True):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.T_ck_ck1, b.T_ck_ck1)
        np.testing.assert_array_equal(a.cov_ck_ck1, b.cov_ck_ck1)


def test_parallel_nets_auto_needs_twice_the_torch_threads_in_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    import torch

    from dynadepth_core.estimator.inference import resolve_parallel_nets

    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: set(range(4)))
    monkeypatch.setattr(torch, "get_num_threads", lambda: 2)
    assert resolve_parallel_nets("auto", cpu) is True
    monkeypatch.setattr(torch, "get_num_threads", lambda: 3)
    assert resolve_parallel_nets("auto", cpu) is False
    assert resolve_parallel_nets("parallel", cpu) is True and resolve_parallel_nets("serial", cpu) is False
    assert resolve_parallel_nets("parallel", cuda) is False  # one stream on the GPU anyway
    with pytest.raises((EstimatorError, ValueError), match="parallel_nets"):
        EstimatorConfig.from_dict({"parallel_nets": "sometimes"})


def test_auto_backend_never_traces_a_foreign_module() -> None:
    """A trace would freeze the stub's Python-side pose lookup into a constant: auto keeps it eager."""
    from tests.core.estimator.sim import T_CB, StubModel, feed_stream, simulate

    sim = simulate()
    est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32"), model=StubModel(sim))
    assert est.runner.backend == "eager" and "not a DynaDepthModel" in est.runner.backend_note
    feed_stream(est, sim, frames=[0, 1, 2])
    assert est.runner.model.pose_calls == [(0, 1), (1, 2)]  # the stub itself ran, per pair
