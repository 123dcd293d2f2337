"""Innovation-matched pose-net noise (estimator.innovation_noise): the running factors recover a known
mis-statement of the net's covariance, alone and inside the estimator on a simulated drive."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.estimator import Estimator, EstimatorConfig, EstimatorConfigError
from dynadepth_core.estimator.innovation_noise import InnovationNoise
from dynadepth_core.nets import PoseOutput
from tests.core.estimator.sim import T_CB, StubModel, feed_stream, simulate


def test_factors_recover_a_known_variance_ratio_after_the_warmup() -> None:
    rng = np.random.default_rng(0)
    stated = np.array([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
    true = stated * np.array([1.0, 4.0, 0.25, 9.0, 0.01, 1.0])
    noise = InnovationNoise(window=5000, warmup=20)
    for i in range(4000):
        assert noise.update(rng.normal(0.0, np.sqrt(true)), stated)
        if i + 1 < 20:
            np.testing.assert_array_equal(noise.factors(), np.ones(6))  # the calibrated covariance meanwhile
    np.testing.assert_allclose(noise.factors(), true / stated, rtol=0.1)
    cov = np.diag(stated)
    np.testing.assert_allclose(np.diag(noise.apply(cov)), stated * noise.factors())


def test_window_forgets_and_bounds_clip_and_bad_input_is_skipped() -> None:
    noise = InnovationNoise(window=10, warmup=1, bounds=(1e-2, 1e2))
    v = np.ones(6)
    for _ in range(50):
        noise.update(np.full(6, 3.0), v)  # r^2 = 9
    for _ in range(100):
        noise.update(np.full(6, 1.0), v)  # then r^2 = 1: the old level is forgotten (8 x 0.9^100)
    np.testing.assert_allclose(noise.factors(), 1.0, rtol=0.01)
    for _ in range(100):
        noise.update(np.zeros(6), v)
    np.testing.assert_allclose(noise.factors(), 1e-2)  # clipped at the lower bound
    n = noise.count
    assert not noise.update(np.full(6, np.nan), v) and not noise.update(np.ones(6), np.zeros(6))
    assert noise.count == n
    noise.clear()
    np.testing.assert_array_equal(noise.factors(), np.ones(6))
    with pytest.raises(ValueError, match="window"):
        InnovationNoise(window=0.5)
    with pytest.raises(ValueError, match="bounds"):
        InnovationNoise(bounds=(2.0, 10.0))


def test_residuals_right_after_a_filter_start_are_not_used() -> None:
    v = np.ones(6)
    noise = InnovationNoise(window=10, warmup=1, settle=2)
    noise.restart()
    assert not noise.update(np.full(6, 100.0), v) and not noise.update(np.full(6, 50.0), v)  # the start's error
    assert noise.update(np.ones(6), v)
    np.testing.assert_allclose(noise.factors(), 1.0)  # the 100-sigma start residual left no trace
    noise.restart()  # a reset: the statistics of this rig are kept, the new start's residuals skipped
    assert not noise.update(np.full(6, 100.0), v)
    np.testing.assert_allclose(noise.factors(), 1.0)
    assert noise.count == 1  # only the one residual after the first start's settling was used
    # without settle the same start residual dominates the exponential mean for dozens of frames
    plain = InnovationNoise(window=10, warmup=1)
    plain.update(np.full(6, 100.0), v)
    for _ in range(40):
        plain.update(np.ones(6), v)
    assert plain.factors()[0] > 30.0  # 1e4 x 0.9^40 / 1 + 1: still ~39 after 40 frames
    with pytest.raises(ValueError, match="settle"):
        InnovationNoise(settle=-1)
    with pytest.raises(EstimatorConfigError, match="pose_noise_settle"):
        EstimatorConfig(pose_noise_settle=-1)


class _NoisyNet(StubModel):
    """The exact pose plus seeded Gaussian translation noise of ``true_std`` per axis; states
    ``meas_std`` (so the covariance it reports is wrong by (true_std / stated)^2)."""

    def __init__(self, sim, true_std: float, stated_std: float) -> None:  # type: ignore[no-untyped-def]
        super().__init__(sim, meas_std=(1e-3, stated_std))
        self.true_std = true_std

    def pose(self, img_a, img_b):  # type: ignore[no-untyped-def]
        out = super().pose(img_a, img_b)
        rng = np.random.default_rng(self._index(img_b))
        noise = rng.normal(0.0, self.true_std, 3).astype(np.float32)
        import torch

        return PoseOutput(out.phi, out.trans + torch.from_numpy(noise)[None], out.cov)


@pytest.mark.parametrize(("true_std", "stated_std"), [(0.03, 0.01), (0.003, 0.03)])
def test_estimator_matches_a_misstated_pose_net_covariance(true_std: float, stated_std: float) -> None:
    """A net that errs 3x more than it states is trusted less, one that errs 10x less is trusted more;
    the factors are an upper bound (the prior's own error is in the residual) and near the truth."""
    sim = simulate(n_frames=60)
    cfg = dict(T_cb=T_CB, precision="fp32", vg_init="nets", pose_scale_std=0.0, pose_noise_window=1000.0)
    est = Estimator(EstimatorConfig(**cfg), model=_NoisyNet(sim, true_std, stated_std))
    res = feed_stream(est, sim)
    # every fused pair's residual but the first pose_noise_settle ones after the filter started
    assert est.pose_noise is not None and est.pose_noise.count == len(res) - 1 - EstimatorConfig().pose_noise_settle
    ratio = (true_std / stated_std) ** 2
    f = est.pose_noise.factors()[3:]
    np.testing.assert_allclose(est.stats.pose_noise_std_scale, np.sqrt(est.pose_noise.factors()))
    assert np.all(f > 0.6 * ratio) and np.all(f < 3.0 * ratio), (f, ratio)  # 1-2.3x measured: a bound
    fixed = Estimator(EstimatorConfig(**cfg, pose_noise_adapt=False), model=_NoisyNet(sim, true_std, stated_std))
    res_fixed = feed_stream(fixed, sim)
    assert fixed.pose_noise is None
    # the fused translation covariance follows the net's real error: wider for the over-confident net,
    # narrower for the cautious one
    tr = [np.trace(r[-1].cov_ck_ck1[3:, 3:]) for r in (res, res_fixed)]
    assert (tr[0] > 1.5 * tr[1]) if ratio > 1 else (tr[0] < tr[1] / 1.5)


def test_config_validates_the_adaptation_options() -> None:
    with pytest.raises(EstimatorConfigError, match="pose_noise_window"):
        EstimatorConfig(pose_noise_window=0.0)
    with pytest.raises(EstimatorConfigError, match="pose_noise_warmup"):
        EstimatorConfig(pose_noise_warmup=0)
    assert EstimatorConfig().pose_noise_adapt and EstimatorConfig().pose_var_scale == (1.0,) * 6
