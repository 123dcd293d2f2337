"""benchmarks.level_error: the horizon spectrum, the causal split, the offset's 1-sigma, and that the oracle
rows really feed the filter tracks with their level error removed (a real pass on a toy bag)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.level_error import (
    level_report,
    offset_sigma,
    pooled_white_equivalent_sigma,
    slow_part,
    white_equivalent_sigma,
)
from dynadepth_core.ekf import CarriedState


def test_white_noise_has_one_sigma_at_every_horizon_and_correlated_noise_grows() -> None:
    rng = np.random.default_rng(0)
    white = rng.normal(0.0, 0.03, 200_000)
    for n in (1, 5, 20):
        assert white_equivalent_sigma(white, n) == pytest.approx(0.03, rel=0.03)
    rho = 0.8  # AR(1): its white equivalent at long horizons is sigma sqrt((1 + rho) / (1 - rho)) = 3 sigma
    ar = np.zeros(200_000)
    w = rng.normal(0.0, 0.03 * np.sqrt(1 - rho**2), len(ar))
    for k in range(1, len(ar)):
        ar[k] = rho * ar[k - 1] + w[k]
    assert white_equivalent_sigma(ar, 1) == pytest.approx(0.03, rel=0.03)
    assert white_equivalent_sigma(ar, 200) == pytest.approx(0.09, rel=0.1)
    assert np.isnan(white_equivalent_sigma(np.zeros(3), 2))  # fewer than two blocks
    # many short drives pooled, each with its own mean removed: still unbiased at a long horizon
    drives = [rng.normal(0.01 * k, 0.03, 60) for k in range(300)]
    assert pooled_white_equivalent_sigma(drives, 20) == pytest.approx(0.03, rel=0.05)


def test_slow_part_is_a_causal_exponential_average() -> None:
    dt, tau = 0.1, 1.0
    step = np.r_[np.zeros(5), np.ones(40)]
    slow = slow_part(step, tau, dt)
    assert np.allclose(slow[:5], 0.0)
    # 10 samples after the step (one time constant): 1 - exp(-1) of it, to the discretisation
    assert slow[5 + 9] == pytest.approx(1.0 - np.exp(-1.0), abs=1e-9)
    assert np.allclose(slow_part(np.full(7, 0.2), tau, dt), 0.2)
    held = slow_part(np.array([0.1, np.nan, np.nan]), tau, dt)
    assert np.allclose(held, 0.1)  # a missing value holds the average


def test_offset_sigma_combines_gravity_and_accelerometer_bias_along_the_velocity() -> None:
    P = np.zeros((18, 18))
    P[9:12, 9:12] = np.eye(3) * 0.2**2
    P[15:18, 15:18] = np.eye(3) * 0.1**2
    state = CarriedState(P, np.array([0.0, 0.0, 10.0]), np.zeros(3), np.zeros(3), np.zeros(3))
    T_cb = np.eye(4)
    assert offset_sigma(state, T_cb) == pytest.approx(np.hypot(0.2, 0.1))
    P[9:12, 15:18] = P[15:18, 9:12] = -np.eye(3) * 0.2 * 0.1  # fully anti-correlated: they cancel
    assert offset_sigma(state, T_cb) == pytest.approx(0.1, abs=1e-9)
    assert offset_sigma(state._replace(v_ck=np.zeros(3)), T_cb) is None  # standing: no direction of travel
    assert offset_sigma(None, T_cb) is None


def test_oracle_rows_remove_the_tracks_level_error_on_a_real_pass(tmp_path: Path) -> None:
    """A rendered 14-frame drive and the shipped model (the tracks need a textured scene): the pass's
    figures, and the oracle that removes all of the level error leaves the tracks' own row without one
    wherever the tracks made the translation."""
    from benchmarks.eval_odometry import run_pass
    from benchmarks.level_error import _level_corrector
    from dynadepth_core.data.synthetic.drive import DriveConfig, SyntheticDrive, write_bag
    from dynadepth_core.evaluation.summary import motion_arrays

    bag = tmp_path / "drive"
    write_bag(SyntheticDrive(DriveConfig(frames=14, width=320, height=96, seed=3)), bag, progress=False)
    opts = {"align_window_s": 0.5, "align_max_window_s": 1.0}  # the filter starts within the drive
    cache = tmp_path / "cache"

    def level(run: object) -> np.ndarray:
        a = motion_arrays(run)  # type: ignore[arg-type]
        assert a is not None
        return np.log(np.linalg.norm(a.est["vision"][:, :3, 3], axis=1) / np.linalg.norm(a.T_gt[:, :3, 3], axis=1))

    base = run_pass(bag, None, "none", opts, cache, None)
    arrays = motion_arrays(base)
    assert arrays is not None and len(arrays.pairs) == len(arrays.T_gt) == 13
    e = level(base)
    assert np.isfinite(e).all() and np.abs(e).max() > 1e-3
    corrected = run_pass(bag, None, "none", opts, cache, None,
                         configure=_level_corrector({p: float(x) for p, x in zip(arrays.pairs, e, strict=True)}))
    after = level(corrected)
    # where the tracks made the translation their level error is gone (the gyro bias estimate the tracks use
    # moves a little with the corrected filter); where they fell back to the pose net nothing is touched
    gone = np.abs(after) < 1e-4
    assert gone.sum() >= 10
    assert np.all(gone | np.isclose(after, e, atol=1e-9))

    report = level_report(bag, None, "none", opts, cache, (1.0,))
    assert report["intervals"] == len(e)
    assert report["level_mean_pct"] == pytest.approx(100 * e.mean())
    assert set(report["oracle_fused_rpe_pct"]) == {"all", "drive_median", "slower_than_1s", "faster_than_1s"}
    assert all(np.isfinite(v) for v in report["oracle_fused_rpe_pct"].values())
    # the filter with the depth net's level error gone entirely does better than with it
    assert report["oracle_fused_rpe_pct"]["all"] < report["fused_rpe_pct"]
    assert report["offset_sigma_m_s2"]["start"] is not None and report["offset_sigma_m_s2"]["end"] is not None
