"""benchmarks.tracks_noise: the step's axes, the per-axis errors and stated sigmas, the white-noise equivalent
of a correlated error, and the figures to configure; EstimatorConfig.tracks_rel_sigma reaches the tracks."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.tracks_noise import (
    ar1_white_equivalent,
    axis_figures,
    configured_sigmas,
    lag1,
    relative_errors,
    suggested,
)
from dynadepth_core.estimator import EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorConfigError
from dynadepth_core.geometry.tracks import cross_covariance, step_axes


def test_step_axes_are_orthonormal_and_match_the_tracks_cross_covariance() -> None:
    rng = np.random.default_rng(1)
    for t in [np.array([0.02, -0.01, 1.0]), rng.normal(size=3), np.array([0.0, 1.0, 0.0])]:
        A = step_axes(t)
        np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(A[0], t / np.linalg.norm(t))
        # the same sideways / vertical directions as geometry.tracks puts its relative sigmas on
        C = cross_covariance(t, 0.03, 0.01)
        n2 = float(t @ t)
        np.testing.assert_allclose(A @ C @ A.T / n2, np.diag([0.0, 0.03**2, 0.01**2]), atol=1e-12)
    with pytest.raises(ValueError, match="zero step"):
        step_axes(np.zeros(3))
    assert not cross_covariance(np.zeros(3), 0.03, 0.01).any()  # a zero step: no cross term


def test_relative_errors_split_a_known_error_and_a_known_covariance() -> None:
    t_true = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    t_est = t_true + np.array([[0.04, 0.02, -0.1], [0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    cov = np.stack([np.diag([0.01, 0.0004, 0.04])] * 3)
    err, sig = relative_errors(t_est, t_true, cov)
    # camera z forward: along = z, sideways s = (uz, 0, -ux) = x, vertical w = u x s = y
    np.testing.assert_allclose(err[0], [-0.05, 0.02, 0.01])
    np.testing.assert_allclose(sig[0], [0.1, 0.05, 0.01])
    np.testing.assert_allclose(err[1], 0.0)
    assert np.isnan(err[2]).all()  # a zero step has no axes


def test_white_noise_equivalent_of_an_ar1_error() -> None:
    rng = np.random.default_rng(0)
    rho, s = 0.6, 0.01
    x = np.zeros(100_000)
    w = rng.normal(0.0, s * np.sqrt(1 - rho**2), len(x))
    for k in range(1, len(x)):
        x[k] = rho * x[k - 1] + w[k]
    assert lag1(x) == pytest.approx(rho, abs=0.02)
    assert ar1_white_equivalent(s, rho) == pytest.approx(s * 2.0)  # sqrt(1.6 / 0.4)
    assert ar1_white_equivalent(s, -0.3) == s  # anti-correlation is not credited
    fig = axis_figures([np.stack([x[:50_000], x[50_000:], 0.5 * x[:50_000]], 1)])
    assert fig["white_ar1"][0] == pytest.approx(2 * s, rel=0.05)
    assert fig["white_block10"][0] == pytest.approx(fig["white_ar1"][0], rel=0.15)
    assert np.isnan(lag1(np.array([1.0, np.nan, 2.0])))


def test_suggested_figures_leave_out_what_the_residuals_already_state() -> None:
    stated = np.tile([0.05, np.hypot(0.02, 0.01), 0.01], (10, 1))
    configured = (0.05, 0.02, 0.01)  # sideways: 0.01 of the stated sigma is the residuals' part
    out = suggested([0.04, np.hypot(0.03, 0.01), 0.005], stated, configured)
    np.testing.assert_allclose(out, [0.04, 0.03, 0.005])


def test_tracks_rel_sigma_is_validated_and_reaches_the_tracks() -> None:
    from dynadepth_core.estimator import Estimator

    assert configured_sigmas({}) == EstimatorConfig().tracks_rel_sigma
    assert configured_sigmas({"tracks_rel_sigma": [0.04, 0.013, 0.007]}) == (0.04, 0.013, 0.007)
    for bad in ([0.04, 0.01], [0.04, -0.01, 0.007], [0.04, float("nan"), 0.007]):
        with pytest.raises(EstimatorConfigError, match=r"tracks_rel_sigma.*benchmarks\.tracks_noise"):
            EstimatorConfig(tracks_rel_sigma=bad)
    opts = Estimator(EstimatorConfig(checkpoint="random", tracks_rel_sigma=[0.04, 0.013, 0.002]))._tracks_opts
    assert (opts.depth_rel_sigma, opts.cross_rel_sigma, opts.cross_y_rel_sigma) == (0.04, 0.013, 0.002)
    assert opts.window == 7  # the tracker's other settings are untouched
