"""benchmarks.eval_odometry's pose-net cache: plain arrays round-trip (no pickle), with and without v/g."""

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
    }
    path = tmp_path / "cache.npz"
    save_store(store, path)
    assert not path.with_suffix(".tmp").exists()
    back = load_store(path)
    assert back.keys() == store.keys()
    for key, (phi, trans, cov, vg) in store.items():
        b_phi, b_trans, b_cov, b_vg = back[key]
        assert np.array_equal(phi, b_phi) and np.array_equal(trans, b_trans) and np.array_equal(cov, b_cov)
        assert (vg is None) == (b_vg is None)
        if vg is not None and b_vg is not None:
            assert np.array_equal(vg[0], b_vg[0]) and np.array_equal(vg[1], b_vg[1])


def test_cached_pass_records_then_replays_the_same_ego_motion(tmp_path: Path) -> None:
    """The cache wraps the estimator's real runner (whatever it is called with, e.g. the focal length):
    a recording pass and a replaying pass give the same fused ego-motion on a toy bag."""
    from benchmarks.eval_odometry import run_pass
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
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 1
    again = summarize(run_pass(bag, str(ckpt), "none", opts, tmp_path / "cache", None))
    a, b = first["ego_motion"]["fused"], again["ego_motion"]["fused"]
    assert a["intervals"] == b["intervals"] == SPEC.frames - 1
    assert a["rpe_trans_m"] == pytest.approx(b["rpe_trans_m"], rel=1e-9)
