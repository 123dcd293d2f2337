"""benchmarks.eval_odometry's pose-net cache: plain arrays round-trip (no pickle), with and without v/g."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
