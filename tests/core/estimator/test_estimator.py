"""Estimator behaviour on simulated streams with a stub model (GT pose net): waiting for IMU,
timeouts, vision-only, resets, fusion tracking ground truth, bounded queues, counters."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.estimator import (
    Estimator,
    EstimatorConfig,
    EstimatorConfigError,
    EstimatorInputError,
    EstimatorResult,
)
from dynadepth_core.nets import PoseOutput
from tests.core.estimator.sim import K_TEST, T_CB, StubModel, feed_stream, index_image, inv, simulate


def make(sim, **kw) -> Estimator:  # type: ignore[no-untyped-def]
    """The stub's velocity/gravity outputs are exact: ``vg_init='nets'`` tests the filter mechanics
    from the first pair; the default alignment initialisation has its own tests below."""
    cfg = EstimatorConfig(**{"T_cb": T_CB, "precision": "fp32", "vg_init": "nets", **kw})
    return Estimator(cfg, model=StubModel(sim))


def assert_spd(m: np.ndarray) -> None:
    np.testing.assert_allclose(m, m.T, atol=1e-12 * max(1.0, np.abs(m).max()))
    assert np.linalg.eigvalsh(m).min() > 0


def rel_odom(results: list[EstimatorResult], i: int) -> np.ndarray:
    return inv(results[0].T_odom_base) @ results[i].T_odom_base


def test_perfect_measurement_fused_odometry_tracks_ground_truth() -> None:
    sim = simulate(n_frames=12)
    est = make(sim)
    res = feed_stream(est, sim)
    assert [r.stamp_ns for r in res] == sim.frame_ns.tolist()
    assert res[0].flags.first_frame and all(not r.flags.vision_only for r in res[1:])
    for k, r in enumerate(res[1:], start=1):
        # The IMU-only prior matches truth: v and g carried across frames stay right (recursive EKF).
        np.testing.assert_allclose(r.T_ck_ck1_imu, sim.T_ck_ck1[k], atol=1e-5)
        np.testing.assert_allclose(r.T_ck_ck1, sim.T_ck_ck1[k], atol=1e-6)
        assert 0.05 < r.gain_norm < 1.0 and r.nis < 1e-3
        for cov in (r.cov_ck_ck1, r.cov_pose, r.cov_twist):
            assert_spd(cov)
        assert r.depth.shape == (64, 128) and np.all(r.depth == 5.0)
    for k in (5, 11):
        np.testing.assert_allclose(rel_odom(res, k), inv(sim.T_w_b[0]) @ sim.T_w_b[k], atol=1e-5)
    # The pose covariance grows along the drive (dead reckoning).
    assert np.trace(res[11].cov_pose) > np.trace(res[5].cov_pose) > np.trace(res[1].cov_pose)
    # Twist: mean body velocity over the last interval, in base_link axes (~2 m/s forward = +x).
    assert res[-1].twist[3] == pytest.approx(np.linalg.norm(sim.v_ck[-1]), rel=0.1)
    s = est.stats
    assert (s.frames_in, s.frames_processed, s.frames_vision_only, s.resets) == (12, 12, 0, 0)
    assert s.imu_in == len(sim.imu_ns) and s.imu_rejected == 0


def test_frame_waits_for_imu_coverage_then_fuses() -> None:
    sim = simulate(n_frames=3)
    est = make(sim)
    t1 = int(sim.frame_ns[1])
    for i, t in enumerate(sim.imu_ns):
        if t < sim.frame_ns[0]:
            est.feed_imu(int(t), sim.gyro[i], sim.accel[i])
    assert len(est.feed_image(int(sim.frame_ns[0]), index_image(0), K_TEST)) == 1  # a first frame never waits
    later = [i for i, t in enumerate(sim.imu_ns) if sim.frame_ns[0] <= t < t1]
    for i in later:
        est.feed_imu(int(sim.imu_ns[i]), sim.gyro[i], sim.accel[i])
    assert est.feed_image(t1, index_image(1), K_TEST) == []  # IMU does not reach t1 yet
    assert not est.has_ready_frame()
    nxt = int(np.searchsorted(sim.imu_ns, t1))
    est.feed_imu(int(sim.imu_ns[nxt]), sim.gyro[nxt], sim.accel[nxt])
    assert est.has_ready_frame()
    (r,) = est.poll()
    assert r.stamp_ns == t1 and not r.flags.vision_only and not r.flags.imu_timeout


def test_timeout_gives_vision_only_with_flag() -> None:
    sim = simulate(n_frames=4)
    est = make(sim, frame_wait_timeout_s=0.05, imu_absent_s=5.0)
    cut = int(sim.frame_ns[2]) - 30_000_000  # IMU stops 30 ms before frame 2
    for i, t in enumerate(sim.imu_ns):
        if t <= sim.frame_ns[1] + 5_000_000:
            est.feed_imu(int(t), sim.gyro[i], sim.accel[i])
    assert len(est.feed_image(int(sim.frame_ns[0]), index_image(0), K_TEST)) == 1
    assert len(est.feed_image(int(sim.frame_ns[1]), index_image(1), K_TEST)) == 1
    for i, t in enumerate(sim.imu_ns):
        if sim.frame_ns[1] + 5_000_000 < t <= cut:
            est.feed_imu(int(t), sim.gyro[i], sim.accel[i])
    t2 = int(sim.frame_ns[2])
    assert est.feed_image(t2, index_image(2), K_TEST) == []
    assert est.poll(now_ns=t2 + 40_000_000) == []  # still within the 50 ms wait
    (r,) = est.poll(now_ns=t2 + 60_000_000)  # the node's clock moved on: time out
    assert r.flags.vision_only and r.flags.imu_timeout and np.isnan(r.nis)
    np.testing.assert_allclose(r.T_ck_ck1, sim.T_ck_ck1[2], atol=1e-6)  # pose net alone
    assert est.stats.frames_imu_timeout == 1


def test_stream_without_imu_is_vision_only_at_once() -> None:
    sim = simulate(n_frames=6)
    est = make(sim)
    res = []
    for k in range(6):
        out = est.feed_image(int(sim.frame_ns[k]), index_image(k), K_TEST)
        assert len(out) == 1 and out[0].flags.vision_only  # never waits for IMU that is not there
        res += out
    assert all(r.flags.imu_timeout for r in res[1:])
    # Pose-net odometry alone still tracks (the stub's pose net is exact).
    np.testing.assert_allclose(rel_odom(res, 5), inv(sim.T_w_b[0]) @ sim.T_w_b[5], atol=1e-5)
    assert est.stats.frames_vision_only == 5


def test_backwards_jump_resets_once_and_keeps_publishing() -> None:
    sim = simulate(n_frames=6)
    est = make(sim)
    first = feed_stream(est, sim)
    second = feed_stream(est, sim)  # the bag plays again: time jumps back by 0.5 s
    assert len(first) == len(second) == 6
    r0 = second[0]
    assert r0.flags.reset and r0.flags.first_frame and "jumped backwards" in r0.flags.reset_reason
    assert sum(r.flags.reset for r in second) == 1 and est.stats.resets == 1
    assert all(not r.flags.vision_only for r in second[1:])
    # REP 105: odom stays continuous across the reset; motion after it chains on.
    np.testing.assert_allclose(r0.T_odom_base, first[-1].T_odom_base, atol=1e-12)
    np.testing.assert_allclose(inv(r0.T_odom_base) @ second[-1].T_odom_base,
                               inv(sim.T_w_b[0]) @ sim.T_w_b[5], atol=1e-5)


def test_long_gap_without_imu_resets_filter() -> None:
    sim = simulate(n_frames=8)
    keep = ~((sim.imu_ns > sim.frame_ns[2] + 20_000_000) & (sim.imu_ns < sim.frame_ns[6] - 20_000_000))
    sim.imu_ns, sim.gyro, sim.accel = sim.imu_ns[keep], sim.gyro[keep], sim.accel[keep]
    est = make(sim, long_gap_s=0.25)
    res = feed_stream(est, sim, frames=[0, 1, 2, 6, 7])
    assert [r.flags.reset for r in res] == [False, False, False, True, False]
    assert res[3].flags.first_frame and "gap of 0.40 s" in res[3].flags.reset_reason
    assert not res[4].flags.vision_only


def test_long_frame_gap_bridged_by_imu_keeps_the_filter() -> None:
    """Frames dropped (slow inference) while the IMU keeps flowing: no reset, the IMU carries the motion."""
    sim = simulate(n_frames=8)
    est = make(sim, long_gap_s=0.25)
    res = feed_stream(est, sim, frames=[0, 1, 2, 6, 7])
    assert [r.flags.reset for r in res] == [False] * 5
    assert not res[3].flags.first_frame and not res[3].flags.vision_only
    assert est.stats.resets == 0


def test_imu_gap_inside_interval_is_not_fused() -> None:
    sim = simulate(n_frames=5)
    keep = ~((sim.imu_ns > sim.frame_ns[2] + 20_000_000) & (sim.imu_ns < sim.frame_ns[2] + 85_000_000))
    sim.imu_ns, sim.gyro, sim.accel = sim.imu_ns[keep], sim.gyro[keep], sim.accel[keep]
    est = make(sim, max_imu_gap_s=0.05)
    res = feed_stream(est, sim)
    assert [r.flags.imu_gap for r in res] == [False, False, False, True, False]
    assert res[3].flags.vision_only and not res[4].flags.vision_only
    assert est.stats.imu_gaps == 1


def test_bad_samples_are_counted_not_raised() -> None:
    sim = simulate(n_frames=2)
    est = make(sim)
    est.feed_imu(100, np.zeros(3), np.ones(3))
    est.feed_imu(100, np.zeros(3), np.ones(3))
    est.feed_imu(90, np.zeros(3), np.ones(3))
    est.feed_imu(110, np.array([np.nan, 0, 0]), np.ones(3))
    s = est.stats
    assert (s.imu_in, s.imu_rejected_duplicate, s.imu_rejected_out_of_order, s.imu_rejected_nonfinite) == (4, 1, 1, 1)
    with pytest.raises(EstimatorInputError, match=r"image must be an \(H, W, 3\) uint8 RGB array"):
        est.feed_image(200, np.zeros((4, 4), np.float32), K_TEST)
    with pytest.raises(EstimatorInputError, match="K must be a finite"):
        est.feed_image(200, index_image(0), np.zeros((3, 3)))
    est.feed_image(300, index_image(0), K_TEST)
    assert est.feed_image(300, index_image(0), K_TEST) == []  # duplicate frame stamp: dropped
    assert est.stats.frames_dropped == 1


def test_pending_frames_are_bounded_keep_newest() -> None:
    sim = simulate(n_frames=6)
    est = make(sim, max_pending_frames=2, frame_wait_timeout_s=10.0, imu_absent_s=10.0)
    for i, t in enumerate(sim.imu_ns[:60]):  # IMU up to ~0.1 s past frame 0 only
        est.feed_imu(int(t), sim.gyro[i], sim.accel[i])
    est.feed_image(int(sim.frame_ns[0]), index_image(0), K_TEST)
    for k in range(2, 6):
        assert est.feed_image(int(sim.frame_ns[k]), index_image(k), K_TEST) == []
    assert est.stats.frames_dropped == 2
    flushed = est.flush()
    assert [r.stamp_ns for r in flushed] == sim.frame_ns[4:].tolist()
    assert all(r.flags.flushed and r.flags.vision_only for r in flushed)


def test_public_reset_can_restart_odometry() -> None:
    sim = simulate(n_frames=4)
    est = make(sim)
    feed_stream(est, sim, frames=[0, 1, 2])
    est.reset("operator request", odometry=True)
    (r,) = est.feed_image(int(sim.frame_ns[3]), index_image(3), K_TEST)
    assert r.flags.reset and r.flags.reset_reason == "operator request"
    np.testing.assert_allclose(r.T_odom_base[:3, 3], 0.0)


class _NanAtFrame(StubModel):
    def pose(self, img_a, img_b):  # type: ignore[no-untyped-def]
        out = super().pose(img_a, img_b)
        if self._index(img_b) == 3:
            out.trans[:] = float("nan")
        return out


def test_nan_pose_net_output_keeps_imu_prior() -> None:
    sim = simulate(n_frames=5)
    est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", vg_init="nets"), model=_NanAtFrame(sim))
    res = feed_stream(est, sim)
    bad = res[3]
    assert bad.flags.bad_measurement and not bad.flags.vision_only
    assert bad.gain_norm < 1e-3  # a zero-information measurement is (almost) ignored
    np.testing.assert_allclose(bad.T_ck_ck1, sim.T_ck_ck1[3], atol=1e-5)  # the IMU prior carries it
    assert all(np.isfinite(r.T_odom_base).all() and np.isfinite(r.cov_pose).all() for r in res)
    np.testing.assert_allclose(rel_odom(res, 4), inv(sim.T_w_b[0]) @ sim.T_w_b[4], atol=1e-4)


def test_unmodelled_accel_widens_the_fused_covariance_and_is_validated() -> None:
    """The process-noise term for correlated velocity errors (docs/EKF.md): more of it, a wider fused covariance."""
    import pytest

    sim = simulate(n_frames=12)
    trans_var = {}
    for extra in (0.0, 1.0):
        results = [r for r in feed_stream(make(sim, unmodelled_accel=extra), sim) if not r.flags.first_frame]
        assert results and not any(r.flags.vision_only for r in results)
        trans_var[extra] = float(np.mean([np.trace(r.cov_ck_ck1[3:, 3:]) for r in results[3:]]))
    assert trans_var[1.0] > 2.0 * trans_var[0.0], trans_var
    with pytest.raises(ValueError, match="unmodelled_accel must be >= 0"):
        EstimatorConfig(unmodelled_accel=-0.1)


def test_default_alignment_initialisation_starts_the_filter_after_one_second() -> None:
    """vg_init='alignment' (default): the pose net alone for the first ~1 s of pairs (align_window_s;
    the default is 2 s), then the filter starts from the visual-inertial alignment (fix_scale 1) -
    never from the v/g heads."""
    sim = simulate(n_frames=20, speed=2.0)
    est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0, baselines=True),
                    model=StubModel(sim))
    res = feed_stream(est, sim)
    init = [r for r in res[1:] if r.flags.initialising]
    assert len(init) == 10 and all(r.flags.vision_only for r in init)  # 10 pairs at 10 Hz = 1 s
    fused = res[11:]
    assert all(not r.flags.vision_only and not r.flags.initialising for r in fused)
    out = est.alignment
    assert out is not None and out.fixed.ok and out.intervals == 10
    assert out.free is not None and out.free.scale == pytest.approx(1.0, abs=0.05)  # diagnostic
    # the state at the end of the window is the truth at that frame
    np.testing.assert_allclose(out.state.v_ck, sim.v_ck[10], atol=0.02)
    np.testing.assert_allclose(out.state.g_ck, sim.g_ck[10], atol=0.02)
    for k, r in enumerate(fused, start=11):
        np.testing.assert_allclose(r.T_ck_ck1, sim.T_ck_ck1[k], atol=2e-3)
        # IMU-only dead reckoning from the same initialisation, never updated by vision
        assert np.isfinite(r.T_ck_ck1_dead_reckoning).all()
        np.testing.assert_allclose(r.T_ck_ck1_dead_reckoning, sim.T_ck_ck1[k], atol=5e-3)
    assert est.stats.frames_vision_only == 10


def test_alignment_window_restarts_after_a_reset() -> None:
    sim = simulate(n_frames=16)
    est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0), model=StubModel(sim))
    res = feed_stream(est, sim)
    assert est.alignment is not None and not res[-1].flags.initialising
    est.reset("test")
    assert est._state is None and est._align.span_s == 0.0  # white-box: the window restarts


def test_nis_gate_rejects_a_pose_net_outlier() -> None:
    sim = simulate(n_frames=14)

    class _Outlier(StubModel):
        def pose(self, img_a, img_b):  # type: ignore[no-untyped-def]
            out = super().pose(img_a, img_b)
            if self._index(img_b) == 9:  # frame 9: 1 m off on every axis (a failing network)
                return PoseOutput(out.phi, out.trans + 1.0, out.cov)
            return out

    est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", vg_init="nets", nis_gate=22.5), model=_Outlier(sim))
    res = feed_stream(est, sim)
    assert res[9].flags.gated and res[9].gain_norm == 0.0
    np.testing.assert_allclose(res[9].T_ck_ck1, sim.T_ck_ck1[9], atol=1e-3)  # the IMU prior, not the outlier
    assert not any(r.flags.gated for i, r in enumerate(res) if i != 9)


def test_pose_scale_std_widens_the_translation_covariance_along_the_motion() -> None:
    sim = simulate(n_frames=6)
    plain = feed_stream(make(sim, pose_scale_std=0.0), sim)
    wide = feed_stream(make(sim, pose_scale_std=0.05), sim)
    d = sim.T_ck_ck1[3][:3, 3] / np.linalg.norm(sim.T_ck_ck1[3][:3, 3])
    along = [float(d @ r.cov_ck_ck1[3:, 3:] @ d) for r in (plain[3], wide[3])]
    assert along[1] > 1.2 * along[0]
    with pytest.raises(EstimatorConfigError, match="pose_scale_std"):
        EstimatorConfig(pose_scale_std=1.5)


class _NoisyPose(StubModel):
    """The stub's pose net with a fixed white error on each pair's translation (keyed by the frame index)."""

    def __init__(self, sim: object, std: float, seed: int) -> None:
        super().__init__(sim, meas_std=(1e-3, std))
        self.err = np.random.default_rng(seed).normal(0.0, std, (len(sim.frame_ns), 3))  # type: ignore[attr-defined]

    def pose(self, img_a: torch.Tensor, img_b: torch.Tensor) -> PoseOutput:
        out = super().pose(img_a, img_b)
        err = torch.from_numpy(self.err[self._index(img_b)]).float()[None]
        return PoseOutput(out.phi, out.trans + err, out.cov)


def test_smoothing_the_start_changes_only_the_initialising_frames() -> None:
    """``align_smooth_min_intervals``: while the alignment window fills, the published translation comes from
    a solve of the window so far (closer to the truth than the visual translation, covariance unchanged);
    the alignment, hence the filter and everything after, is the same as without it."""
    sim = simulate(n_frames=30, speed=6.0)
    late_err: dict[int, list[np.ndarray]] = {0: [], 6: []}
    for seed in range(4):
        runs = {}
        for n in (0, 6):
            est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=2.0,
                                            align_smooth_min_intervals=n), model=_NoisyPose(sim, 0.05, seed))
            runs[n] = feed_stream(est, sim)
        init = [k for k, r in enumerate(runs[0]) if r.flags.initialising]
        assert init == list(range(1, 21))
        err = {n: np.array([runs[n][k].T_ck_ck1[:3, 3] - sim.T_ck_ck1[k][:3, 3] for k in init]) for n in runs}
        np.testing.assert_array_equal(err[0][:5], err[6][:5])  # fewer than 6 intervals: the visual translation
        for n in runs:
            late_err[n].append(err[n][10:])
        for k in init:
            np.testing.assert_array_equal(runs[6][k].cov_ck_ck1, runs[0][k].cov_ck_ck1)
        for a, b in zip(runs[0][21:], runs[6][21:], strict=True):  # the same alignment: the same filter
            assert not a.flags.initialising
            np.testing.assert_allclose(b.T_ck_ck1, a.T_ck_ck1, atol=1e-12)
    rms = {n: float(np.sqrt(np.mean(np.concatenate(e) ** 2))) for n, e in late_err.items()}
    assert rms[6] < 0.75 * rms[0], rms
    for bad in (-1, 2.5, True, "six"):
        with pytest.raises(ValueError, match="align_smooth_min_intervals"):
            EstimatorConfig(align_smooth_min_intervals=bad)  # type: ignore[arg-type]
    assert EstimatorConfig(align_smooth_min_intervals=6.0).align_smooth_min_intervals == 6  # a YAML float
