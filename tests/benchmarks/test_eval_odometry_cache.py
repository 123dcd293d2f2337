"""benchmarks.eval_odometry's cache: plain arrays round-trip (no pickle), with and without v/g and depth maps;
a cached pass scores what an uncached one does (the tracks' translation needs the real depth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.eval_odometry import load_store, save_store


def test_pose_cache_round_trips_without_pickle(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    store = {
        "a1:b2:0": (rng.normal(size=3), rng.normal(size=3), np.diag(rng.uniform(size=6)), None),
        "b2:c3:1": (rng.normal(size=3), rng.normal(size=3), np.eye(6), (rng.normal(size=3), rng.normal(size=3))),
        "depth:c3:0.58": rng.uniform(1, 80, size=(1, 1, 4, 8)).astype(np.float32),
    }
    path = tmp_path / "cache.npz"
    save_store(store, path)
    assert not path.with_suffix(".tmp").exists()
    back = load_store(path)
    assert back.keys() == store.keys()
    assert np.array_equal(back["depth:c3:0.58"], store["depth:c3:0.58"])
    assert back["depth:c3:0.58"].dtype == np.float32
    for key, value in store.items():
        if key.startswith("depth:"):
            continue
        phi, trans, cov, vg = value
        b_phi, b_trans, b_cov, b_vg = back[key]
        assert np.array_equal(phi, b_phi) and np.array_equal(trans, b_trans) and np.array_equal(cov, b_cov)
        assert (vg is None) == (b_vg is None)
        if vg is not None and b_vg is not None:
            assert np.array_equal(vg[0], b_vg[0]) and np.array_equal(vg[1], b_vg[1])


def test_cached_pass_records_then_replays_the_same_ego_motion(tmp_path: Path) -> None:
    """The cache wraps the estimator's real runner (whatever it is called with, e.g. the focal length):
    a recording pass and a replaying pass give the fused ego-motion of a pass without the cache on a toy
    bag. (Until 2026-12-24 the cache handed the estimator a constant 10 m depth and skipped the tracks.)"""
    from benchmarks.eval_odometry import LAST_ESTIMATOR, run_pass
    from dynadepth_core.data.toy_bag import write_toy_bag
    from dynadepth_core.evaluation.summary import summarize
    from dynadepth_core.nets import ModelConfig, build_model
    from dynadepth_core.training.checkpoint import save_checkpoint
    from tests.core.evaluation.oracle import SPEC

    bag = write_toy_bag(tmp_path / "toy", SPEC)
    ckpt = tmp_path / "tiny.pt"
    cfg = ModelConfig(encoder_width=0.125, pose_encoder_width=0.125, decoder_width=0.25, height=64, width=128,
                      scales=(0,), vg_net="shared", focal_ref_over_width=0.58)
    save_checkpoint(ckpt, build_model(cfg).eval(), {}, {"step": 1})
    opts = {"input_size": (64, 128)}
    first = summarize(run_pass(bag, str(ckpt), "none", opts, tmp_path / "cache", None))
    stats = LAST_ESTIMATOR[0].stats  # the tracks' translation was tried on every pair, as without the cache
    assert stats.tracks_used + stats.tracks_fallbacks == SPEC.frames - 1
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 1
    again = summarize(run_pass(bag, str(ckpt), "none", opts, tmp_path / "cache", None))
    a, b = first["ego_motion"]["fused"], again["ego_motion"]["fused"]
    assert a["intervals"] == b["intervals"] == SPEC.frames - 1
    assert a["rpe_trans_m"] == pytest.approx(b["rpe_trans_m"], rel=1e-9)
    plain = summarize(run_pass(bag, str(ckpt), "none", opts, None, None))["ego_motion"]
    for row in ("fused", "vision"):
        assert plain[row]["rpe_trans_m"] == pytest.approx(first["ego_motion"][row]["rpe_trans_m"], rel=1e-9)


def test_cached_runner_hands_the_estimator_real_images_and_the_real_depth() -> None:
    """What the tracks' translation needs from the runner: a tensor image to track on and the depth net's
    depth to lift with, recorded once and replayed bit for bit (the old cache gave a hash and 10 m)."""
    import torch

    from benchmarks.eval_odometry import CachedRunner
    from dynadepth_core.estimator import Estimator, EstimatorConfig
    from tests.core.estimator.test_replay import textured

    real = Estimator(EstimatorConfig(checkpoint="random", input_size=(64, 128))).runner
    store: dict = {}
    rec = CachedRunner(real, store, record=True)
    img = rec.preprocess(textured(3))
    assert isinstance(img, torch.Tensor)  # the estimator tracks only on tensors
    want = real.depth_to_numpy(real.depth(real.preprocess(textured(3)), 0.6), (32, 64), None)
    got = rec.depth_to_numpy(rec.depth(img, 0.6), (32, 64), None)
    assert np.array_equal(want, got) and np.isfinite(got).all() and float(np.ptp(got)) > 0
    replay = CachedRunner(real, store, record=False)
    again = replay.depth_to_numpy(replay.depth(replay.preprocess(textured(3)), 0.6), (32, 64), None)
    assert np.array_equal(again, want)
    assert replay.run_async(lambda a, b: a + b, 2, 3)() == 5
    with pytest.raises(KeyError, match="cache miss"):
        replay.depth(replay.preprocess(textured(4)), 0.6)
