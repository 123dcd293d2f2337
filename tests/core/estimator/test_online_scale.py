"""The depth net's scale measured online from the IMU (estimator.online_scale): recovers a known scale
on an excited 6-DoF clip, stays unapplied on a constant-velocity clip, and the estimator's config and
``auto`` resolution."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.bench_estimator import HANDHELD_MOTION, scaled_intervals
from dynadepth_core.estimator import EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorConfigError
from dynadepth_core.estimator.estimator import _online_scale_mode
from dynadepth_core.estimator.online_scale import OnlineScale
from dynadepth_core.imu import ImuNoise, SinusoidTrajectory
from tests.core.estimator.sim import T_CB

NOISE = ImuNoise(1e-3, 1e-2, 1e-5, 1e-4)
HANDHELD = SinusoidTrajectory(**HANDHELD_MOTION)
CRUISE = SinusoidTrajectory(v_w0=np.array([1.2, 0.0, 0.0]), amp_p=np.zeros(3), amp_r=np.zeros(3))


def _feed(online: OnlineScale, traj: SinusoidTrajectory, net_over_metric: float, seconds: float,
          seed: int = 0) -> None:
    """10 Hz frames whose visual translation is ``net_over_metric`` x the true one (a depth net whose depth is
    that factor too far) plus noise, with a 200 Hz IMU, fed interval by interval."""
    for interval in scaled_intervals(traj, T_CB, seconds, 10.0, 200.0, net_over_metric, NOISE, seed):
        online.add(*interval)


def test_recovers_the_scale_of_a_depth_net_25_percent_too_far() -> None:
    online = OnlineScale(T_CB, NOISE, window_s=3.0)
    assert online.scale == 1.0 and not online.applied
    _feed(online, HANDHELD, 1.25, seconds=12.0)
    snap = online.snapshot()
    assert snap.windows_used >= 3, snap
    assert online.applied
    # metric = s * net: the net's translations are 1.25x too long -> s = 0.8
    assert abs(online.scale - 0.8) < 0.02, snap
    assert snap.rel_std < 0.05


def test_constant_velocity_is_not_applied() -> None:
    """No excitation: scale and gravity tilt are not separable; the estimate must not be applied."""
    online = OnlineScale(T_CB, NOISE, window_s=3.0)
    _feed(online, CRUISE, 1.25, seconds=9.0)
    snap = online.snapshot()
    assert not online.applied and online.scale == 1.0, snap
    assert snap.windows_used == 0 and snap.windows_ill_conditioned > 0, snap  # skipped and counted


def test_a_broken_chain_restarts_the_window() -> None:
    online = OnlineScale(T_CB, NOISE, window_s=3.0)
    _feed(online, HANDHELD, 1.25, seconds=2.5)
    online.break_chain()
    _feed(online, HANDHELD, 1.25, seconds=2.5, seed=1)
    assert online.snapshot().windows_used == 0  # neither piece alone spans a window


def test_bad_parameters_name_the_key() -> None:
    with pytest.raises(ValueError, match="apply_std"):
        OnlineScale(T_CB, NOISE, apply_std=0.0)
    with pytest.raises(ValueError, match="solve_every"):
        OnlineScale(T_CB, NOISE, solve_every=0)


def test_config_checks_and_auto_resolution() -> None:
    with pytest.raises(EstimatorConfigError, match="visual_translation: tracks"):
        EstimatorConfig(online_scale="imu", visual_translation="pose_net", device="cpu")
    with pytest.raises(EstimatorConfigError, match="online_scale"):
        EstimatorConfig(online_scale="lidar", device="cpu")
    with pytest.raises(EstimatorConfigError, match="online_scale_apply_std"):
        EstimatorConfig(online_scale_apply_std=-1.0, device="cpu")
    imu_meta = {"train_config": {"method": {"velocity_source": "imu"}}}
    gnss_meta = {"train_config": {"method": {"velocity_source": "gnss"}}}
    oracle_meta = {"train_config": {"method": {"velocity_source": "oracle"}}}
    auto = EstimatorConfig(device="cpu")
    assert _online_scale_mode(auto, imu_meta) == "imu" and _online_scale_mode(auto, gnss_meta) is None
    assert _online_scale_mode(EstimatorConfig(online_scale="gnss", device="cpu"), gnss_meta) == "gnss"
    assert _online_scale_mode(auto, oracle_meta) is None and _online_scale_mode(auto, {"checkpoint": "random"}) is None
    assert _online_scale_mode(EstimatorConfig(online_scale="off", device="cpu"), imu_meta) is None
    assert _online_scale_mode(EstimatorConfig(online_scale="imu", device="cpu"), gnss_meta) == "imu"
    assert _online_scale_mode(EstimatorConfig(visual_translation="pose_net", device="cpu"), imu_meta) is None


def test_gnss_distance_windows() -> None:
    """``online_scale: gnss``: the ratio of the GNSS distance to the net's translation over 2 s windows."""
    online = OnlineScale(T_CB, NOISE, window_s=2.0, solve_every=10)
    rng = np.random.default_rng(0)
    for k in range(60):  # 10 Hz, 10 m/s; the net's steps 1.25 x too long, GNSS speed 0.05 m/s noise
        visual = 1.25 * (1.0 + 0.03 * rng.normal())
        online.add_distance(k * 100_000_000, 0.1, 1.0 + rng.normal(0, 0.005), 0.005**2, visual)
    snap = online.snapshot()
    assert snap.windows_used >= 4 and online.applied, snap
    assert abs(online.scale - 0.8) < 0.02, snap
    online.add_distance(61 * 100_000_000, 0.1, 0.0, 0.0, 0.0)  # standing still: no window of its own
    assert online.applied


def test_imu_samples_that_do_not_cover_an_interval_restart_the_chain() -> None:
    """A malformed window (samples ending before the interval does) must not raise into the estimator."""
    online = OnlineScale(T_CB, NOISE, window_s=0.3, solve_every=1)
    stamps = np.arange(0, 100_000_001, 5_000_000, dtype=np.int64)
    gyro, accel = np.zeros((stamps.size, 3)), np.tile([0.0, 0.0, 9.81], (stamps.size, 1))
    T = np.eye(4)
    T[2, 3] = 0.1
    for k in range(4):  # the interval claims [k, k + 1] x 100 ms but the samples stop at 100 ms
        online.add(stamps, gyro, accel, k * 100_000_000, (k + 1) * 100_000_000, T, np.eye(6) * 1e-4)
    snap = online.snapshot()
    assert snap.windows_used == 0 and snap.windows_ill_conditioned >= 1 and not online.applied, snap


def test_the_applied_scale_multiplies_the_published_depth_before_its_cap() -> None:
    """With a scale applied, the published depth is the net's times s, and ``max_output_depth_m`` caps the
    scaled depth (not the net's): a point the net puts beyond the cap but s brings inside stays."""
    import math

    from dynadepth_core.estimator import Estimator

    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (96, 320, 3), dtype=np.uint8)
    K = np.array([[200.0, 0, 160], [0, 200.0, 48], [0, 0, 1]])
    plain = Estimator(EstimatorConfig(checkpoint="random", device="cpu", precision="fp32", online_scale="off"))
    net = plain.feed_image(1_000_000_000, image, K)[0].depth
    cap = float(np.nanpercentile(net, 50))
    est = Estimator(EstimatorConfig(checkpoint="random", device="cpu", precision="fp32", online_scale="imu",
                                    max_output_depth_m=cap))
    assert est.online_scale is not None
    online = est.online_scale  # as if measured: s = 0.5 with no uncertainty, applied
    online._x, online._P, online._applied = math.log(0.5), 0.0, True
    res = est.feed_image(1_000_000_000, image, K)[0]
    assert res.depth_scale == pytest.approx(0.5)
    expect = net * np.float32(0.5)
    expect[expect > cap] = np.nan
    np.testing.assert_allclose(res.depth, expect, rtol=1e-5, equal_nan=True)
    assert np.isfinite(res.depth[net > cap]).any()  # beyond the cap for the net, inside it once scaled
