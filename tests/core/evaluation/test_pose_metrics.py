"""Pose metrics on hand-made trajectories, and NEES on samples from a known Gaussian."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.pose_metrics import (
    ate,
    chain_motions,
    nees,
    nees_summary,
    pose_error_vectors,
    relative_errors,
    rpe,
    sigma_thresholds,
)


def _motion(rotvec: tuple[float, float, float], trans: tuple[float, float, float]) -> np.ndarray:
    t_ab = np.eye(4)
    t_ab[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    t_ab[:3, 3] = trans
    return t_ab


def _curve(n: int = 20) -> np.ndarray:
    """A car-like drive: 1 m forward (z) per frame while turning 3 deg per frame about y."""
    return np.stack([_motion((0.0, math.radians(3.0), 0.0), (0.0, 0.0, 1.0)) for _ in range(n)])


def test_rpe_of_hand_made_errors() -> None:
    gt = _curve()
    est = gt @ _motion((0.0, math.radians(2.0), 0.0), (0.0, 0.0, 0.1))
    trans, rot = relative_errors(gt, est)
    np.testing.assert_allclose(trans, 0.1, atol=1e-12)
    np.testing.assert_allclose(rot, 2.0, atol=1e-9)
    stats = rpe(gt, est)
    assert stats["rpe_trans_m"] == pytest.approx(0.1)
    assert stats["rpe_rot_deg"] == pytest.approx(2.0)
    assert stats["gt_step_m"] == pytest.approx(1.0)
    assert rpe(gt, gt)["rpe_trans_m"] == pytest.approx(0.0, abs=1e-12)


def test_ate_alignments() -> None:
    gt_rel = _curve()
    t_w_gt = chain_motions(gt_rel)
    assert t_w_gt.shape == (21, 4, 4)
    # a rigidly moved copy has zero ATE after SE(3) alignment but not without alignment
    offset = _motion((0.1, -0.2, 0.3), (5.0, -2.0, 1.0))
    moved = offset @ t_w_gt
    assert ate(t_w_gt, moved)["ate_m"] == pytest.approx(0.0, abs=1e-9)
    assert ate(t_w_gt, moved, alignment="none")["ate_m"] > 1.0
    # a 10 % too long trajectory: sim3 recovers the scale, se3 does not
    scaled = t_w_gt.copy()
    scaled[:, :3, 3] *= 1.1
    sim3 = ate(t_w_gt, scaled, alignment="sim3")
    assert sim3["ate_m"] == pytest.approx(0.0, abs=1e-9)
    assert sim3["scale"] == pytest.approx(1 / 1.1)
    se3 = ate(t_w_gt, scaled)
    assert se3["ate_m"] > 0.2 and se3["scale"] == 1.0 and se3["alignment"] == "se3"
    # the unaligned error of a trajectory anchored at the same start: last pose off by 10 % of its distance
    none = ate(t_w_gt, scaled, alignment="none")
    assert none["ate_max_m"] == pytest.approx(0.1 * np.linalg.norm(t_w_gt[-1, :3, 3]))


def test_ate_straight_line_falls_back_to_origin_alignment() -> None:
    line = chain_motions(np.stack([_motion((0, 0, 0), (0, 0, 1.0))] * 5))
    longer = chain_motions(np.stack([_motion((0, 0, 0), (0, 0, 1.2))] * 5))
    out = ate(line, longer)
    assert out["alignment"].startswith("origin")
    assert out["ate_max_m"] == pytest.approx(1.0)


def test_error_vector_convention_round_trip() -> None:
    rng = np.random.default_rng(1)
    gt = _curve(50)
    dphi = rng.normal(scale=0.01, size=(50, 3))
    dp = rng.normal(scale=0.05, size=(50, 3))
    est = gt.copy()
    # R_gt = R_est Exp(dphi)  <=>  R_est = R_gt Exp(dphi)^T ; p_gt = p_est + dp
    est[:, :3, :3] = gt[:, :3, :3] @ np.swapaxes(Rotation.from_rotvec(dphi).as_matrix(), 1, 2)
    est[:, :3, 3] = gt[:, :3, 3] - dp
    np.testing.assert_allclose(pose_error_vectors(gt, est), np.concatenate([dphi, dp], 1), atol=1e-12)


def test_nees_of_a_known_gaussian_is_about_six() -> None:
    rng = np.random.default_rng(7)
    n = 20000
    a = rng.normal(size=(6, 6))
    cov = a @ a.T + 0.1 * np.eye(6)
    samples = rng.multivariate_normal(np.zeros(6), cov, size=n)
    covs = np.broadcast_to(cov, (n, 6, 6))
    out = nees_summary(samples, covs)
    assert out["nees"] == pytest.approx(6.0, abs=0.15)  # std of the mean is sqrt(12 / n) = 0.024
    for k, expected in ((1, 0.6827), (2, 0.9545), (3, 0.9973)):
        assert out["within_sigma"][f"{k}sigma"] == pytest.approx(expected, abs=0.015)
        assert np.allclose(out["within_sigma_per_axis"][f"{k}sigma"], expected, atol=0.02)
    # an overconfident covariance (4x too small) gives NEES about 24
    assert nees(samples, covs / 4).mean() == pytest.approx(24.0, rel=0.05)


def test_chi_square_thresholds_and_bad_covariance() -> None:
    thresholds = sigma_thresholds(6)
    assert thresholds[1] == pytest.approx(7.04, abs=0.01)
    assert thresholds[2] == pytest.approx(12.85, abs=0.01)
    assert thresholds[3] == pytest.approx(20.06, abs=0.02)
    with pytest.raises(EvaluationError, match="not positive definite"):
        nees(np.ones((1, 6)), -np.eye(6)[None])
    with pytest.raises(EvaluationError, match=r"\(N, 4, 4\)"):
        rpe(np.eye(3), np.eye(3))
