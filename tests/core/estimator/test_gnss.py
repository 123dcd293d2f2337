"""GNSS velocity in the estimator: speed updates of the filter, the camera+IMU shadow, bad messages."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.estimator import Estimator, EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorConfigError
from dynadepth_core.estimator.gnss import GnssBuffer, GnssSample, speed_and_variance, speeds_at, triad_rotation
from dynadepth_core.imu import SinusoidTrajectory
from tests.core.estimator.sim import T_CB, SimStream, StubModel, feed_stream, simulate


def _gnss_epochs(sim: SimStream, scale: float = 1.0) -> list[tuple[int, np.ndarray]]:
    """Velocity epochs in a level frame (world = ENU here) at frame + 37 ms, interpolated from the truth."""
    v_w = np.einsum("nij,nj->ni", sim.T_w_b[:, :3, :3], np.einsum("ij,nj->ni", T_CB[:3, :3].T, sim.v_ck))
    t = sim.frame_ns[:-1] + 37_000_000
    return [(int(tt), scale * np.array([np.interp(tt, sim.frame_ns, v_w[:, j]) for j in range(3)])) for tt in t]


def test_gnss_speed_corrects_a_biased_pose_net_and_keeps_the_camera_imu_shadow() -> None:
    sim = simulate(n_frames=40, speed=8.0)
    # a pose net 10 % long along the motion: the camera + IMU filter inherits the scale, GNSS fixes it
    model = StubModel(sim, meas_std=(1e-3, 2e-2))
    model.pose_bias = 0.1 * sim.T_ck_ck1[1][:3, 3]
    cfg = EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0, baselines=True)
    res = feed_stream(Estimator(cfg, model=model), sim, gnss=_gnss_epochs(sim))
    filt = [r for r in res[12:] if not r.flags.initialising]
    assert filt and all(r.flags.gnss_aided for r in filt) and all(np.isfinite(r.T_ck_ck1_vio).all() for r in filt)
    truth = np.array([np.linalg.norm(sim.T_ck_ck1[round((r.stamp_ns - sim.frame_ns[0]) / 1e8)][:3, 3])
                      for r in filt])
    err_gnss = np.abs(np.array([np.linalg.norm(r.T_ck_ck1[:3, 3]) for r in filt]) - truth).mean()
    err_vio = np.abs(np.array([np.linalg.norm(r.T_ck_ck1_vio[:3, 3]) for r in filt]) - truth).mean()
    assert err_gnss < 0.3 * err_vio, (err_gnss, err_vio)
    assert err_gnss < 0.02  # m per 0.8 m frame
    assert np.isfinite(filt[-1].gnss_speed_nis)
    # the GNSS dead-reckoning baseline exists once the filter runs
    assert np.isfinite(filt[-1].T_ck_ck1_gnss).all()


def test_without_gnss_messages_nothing_changes() -> None:
    sim = simulate(n_frames=16, speed=4.0)
    cfg = EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0, baselines=True)
    res = feed_stream(Estimator(cfg, model=StubModel(sim)), sim, gnss=[])
    assert not any(r.flags.gnss_aided for r in res)
    assert all(not np.isfinite(r.T_ck_ck1_vio).any() for r in res)  # no shadow: T_ck_ck1 is camera + IMU


def test_bad_gnss_messages_are_counted_not_raised_and_an_outlier_is_gated() -> None:
    sim = simulate(n_frames=30, speed=8.0)
    epochs = _gnss_epochs(sim)
    epochs[20] = (epochs[20][0], epochs[20][1] * 2.0)  # one epoch twice the speed
    est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0), model=StubModel(sim))
    assert not est.feed_gnss(int(sim.frame_ns[0]) - 1, np.array([np.nan, 0.0, 0.0]))
    assert not est.feed_gnss(int(sim.frame_ns[0]) - 1, np.zeros(2))
    res = feed_stream(est, sim, gnss=epochs)
    assert not est.feed_gnss(epochs[-1][0] - 50_000_000, np.ones(3))  # older than the newest: out of order
    stats = est.stats
    assert stats.gnss_rejected == 3 and stats.gnss_gated == 1 and stats.gnss_updates > 10
    gated = [r for r in res if r.flags.gnss_gated]
    assert len(gated) == 1 and gated[0].stamp_ns == sim.frame_ns[21]


def test_the_default_runs_only_the_published_filter_and_gives_the_same_output() -> None:
    """baselines=False (the node's default) skips the shadow filters; the published motion is
    bit-identical to a run with the baselines on."""
    sim = simulate(n_frames=30, speed=8.0)
    runs = []
    for baselines in (False, True):
        cfg = EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0, baselines=baselines)
        runs.append(feed_stream(Estimator(cfg, model=StubModel(sim)), sim, gnss=_gnss_epochs(sim)))
    off, on = runs
    assert any(r.flags.gnss_aided for r in off)
    for a, b in zip(off, on, strict=True):
        if not a.flags.initialising:  # (while initialising T_ck_ck1_vio is the gyro + pose-net motion: free)
            assert not np.isfinite(a.T_ck_ck1_vio).any() and not np.isfinite(a.T_ck_ck1_dead_reckoning).any()
            assert not np.isfinite(a.T_ck_ck1_gnss).any()
        np.testing.assert_array_equal(a.T_ck_ck1, b.T_ck_ck1)
        np.testing.assert_array_equal(a.cov_pose, b.cov_pose)
    assert np.isfinite(on[-1].T_ck_ck1_vio).all() and np.isfinite(on[-1].T_ck_ck1_dead_reckoning).all()


def test_gnss_helpers() -> None:
    s = GnssSample(0, np.array([3.0, 4.0, 0.0]), np.array([0.01, 0.04, np.nan]))
    speed, var = speed_and_variance(s, 1e-4)
    assert speed == pytest.approx(5.0) and var == pytest.approx(0.36 * 0.01 + 0.64 * 0.04)
    buf = GnssBuffer()
    for k in range(3):
        assert buf.push(k * 100_000_000, np.array([10.0 + k, 0.0, 0.0]), np.full(3, 0.01)) is None
    out = speeds_at(buf.snapshot(), np.array([-50_000_000, 50_000_000, 250_000_000]), 1e-4)
    assert out is not None
    np.testing.assert_allclose(out[0], [9.5, 10.5, 12.5])  # extrapolated linearly at both ends
    assert out[1][0] > 0.01 and out[1][2] > 0.01
    a1, a2 = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    R = triad_rotation(a1, a2, np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(R @ np.array([0.0, 1.0, 0.0]), a1, atol=1e-12)
    np.testing.assert_allclose(R @ np.array([0.0, 0.0, 1.0]), a2, atol=1e-12)


def test_wheeled_vehicle_start_takes_the_vehicle_direction_not_a_failing_pose_net() -> None:
    """While the filter initialises with GNSS, the published translation is the GNSS distance along a
    direction: the pose net's by default, the vehicle's forward chord with ``nonholonomic_std`` (a
    pose net pointing 20 % sideways then does not steer the start-up frames)."""
    # a vehicle driving along its own x axis (no side slip): straight, with a forward sway of speed
    traj = SinusoidTrajectory(v_w0=np.array([8.0, 0.0, 0.0]), amp_p=np.array([0.5, 0.0, 0.0]),
                              amp_r=np.zeros(3))
    sim = simulate(n_frames=14, speed=8.0, traj=traj)
    lateral = np.array([0.2 * np.linalg.norm(sim.T_ck_ck1[1][:3, 3]), 0.0, 0.0])  # camera x = right
    errs = {}
    for nh in (None, 0.1):
        cfg = EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0, nonholonomic_std=nh)
        res = feed_stream(Estimator(cfg, model=StubModel(sim, pose_bias=lateral)), sim, gnss=_gnss_epochs(sim))
        init = [(k, r) for k, r in enumerate(res) if r.flags.initialising and r.flags.gnss_aided]
        assert len(init) >= 5
        errs[nh] = max(float(np.linalg.norm(r.T_ck_ck1[:3, 3] - sim.T_ck_ck1[k][:3, 3])) for k, r in init)
        assert all(np.isfinite(r.cov_ck_ck1).all() for _, r in init)
    step = float(np.linalg.norm(sim.T_ck_ck1[1][:3, 3]))
    assert errs[None] > 0.1 * step  # the pose net's sideways direction, scaled to the GNSS distance
    assert errs[0.1] < 0.02 * step, errs


def test_the_wheeled_vehicle_yaml_is_the_profile_in_code() -> None:
    from pathlib import Path

    import yaml

    from dynadepth_core.estimator.config import WHEELED_VEHICLE

    path = Path(__file__).resolve().parents[3] / "config" / "estimator" / "wheeled_vehicle.yaml"
    assert yaml.safe_load(path.read_text()) == WHEELED_VEHICLE
    EstimatorConfig(**WHEELED_VEHICLE)  # valid fields and values


def _yawed(T_base_imu: np.ndarray, yaw: float) -> np.ndarray:
    """``T_base_imu`` with base_link turned so that the constraint's direction of travel moves by ``yaw`` (the
    constraint applies in ``Rz(-yaw) R_base_b``, ``MountYaw.travel_rotation``)."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = T_base_imu.copy()
    out[:3, :3] = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ T_base_imu[:3, :3]
    return out


@pytest.mark.parametrize("gnss", [True, False])
def test_the_constraints_unobserved_yaw_is_considered_as_far_as_the_fused_motion_follows_it(gnss: bool) -> None:
    """``nonholonomic_yaw_std``: a car's direction of travel is a few tenths of a degree off base_link's x
    axis, which the no-side-slip constraint cannot see. The published relative motion gets ``sigma^2 s s^T``
    on its translation, s = d t / d yaw measured by a shadow filter (Schmidt consider by perturbation), and
    the motion itself is the same. s must be what the whole pipeline does: the fused translation of an
    estimator whose constraint really is turned (base_link yawed in ``T_base_imu``), by finite difference.
    The visual measurement sees the direction here, so the motion follows the constraint only in part: the
    term is below the full ``(sigma |t|)^2`` sideways the estimator used to add. The odometry's position gets
    the whole yaw's cross-track drift, ``sigma^2 (z x p)(z x p)^T`` (on slipping drives the drift is that large)."""
    traj = SinusoidTrajectory(v_w0=np.array([8.0, 0.0, 0.0]), amp_p=np.array([0.5, 0.0, 0.0]), amp_r=np.zeros(3))
    sim = simulate(n_frames=30, speed=8.0, traj=traj)
    base = EstimatorConfig(T_cb=T_CB).T_base_imu
    out = {}
    for name, yaw_std, turn in (("plain", 0.0, 0.0), ("considered", 0.01, 0.0), ("turned", 0.0, 2e-4)):
        cfg = EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0, nonholonomic_std=0.1,
                              nonholonomic_yaw_std=yaw_std, T_base_imu=_yawed(base, turn))
        out[name] = feed_stream(Estimator(cfg, model=StubModel(sim)), sim, gnss=_gnss_epochs(sim) if gnss else None)
    fused = [k for k, r in enumerate(out["plain"]) if not r.flags.initialising and not r.flags.vision_only
             and (r.flags.gnss_aided or not gnss)]
    assert len(fused) >= 3
    fractions = []
    for k in fused:
        a, b, c = out["plain"][k], out["considered"][k], out["turned"][k]
        np.testing.assert_allclose(b.T_ck_ck1, a.T_ck_ck1, atol=1e-12)
        sens = (c.T_ck_ck1[:3, 3] - a.T_ck_ck1[:3, 3]) / 2e-4  # the whole pipeline's d t / d yaw
        d = b.cov_ck_ck1 - a.cov_ck_ck1
        np.testing.assert_allclose(d[:3, :], 0.0, atol=1e-15)
        w, V = np.linalg.eigh(d[3:, 3:])
        assert w.min() > -1e-15 and w[1] < 1e-6 * max(w[2], 1e-30)  # sigma^2 s s^T: rank one, PSD
        s_shadow = np.sqrt(max(w[2], 0.0)) / 0.01 * V[:, 2]
        s_shadow = s_shadow if float(s_shadow @ sens) >= 0 else -s_shadow
        step = float(np.linalg.norm(a.T_ck_ck1[:3, 3]))
        assert np.linalg.norm(s_shadow - sens) <= 0.05 * np.linalg.norm(sens) + 0.002 * step, (k, s_shadow, sens)
        y_c = (T_CB[:3, :3] @ base[:3, :3].T)[:, 1]  # base_link's y (left) in camera axes
        fractions.append(abs(float(sens @ y_c)) / step)
    assert 0.02 < float(np.median(fractions)) < 0.9, fractions  # followed in part, not all of it
    last_a, last_b = out["plain"][fused[-1]], out["considered"][fused[-1]]
    p = last_a.T_odom_base[:3, 3]
    grow = np.linalg.eigvalsh(last_b.cov_pose[3:, 3:] - last_a.cov_pose[3:, 3:]).max()
    assert grow >= (0.01 * np.linalg.norm(p[:2])) ** 2  # the odometry: the whole yaw's cross-track drift
    with pytest.raises(EstimatorConfigError, match="nonholonomic_yaw_std"):
        EstimatorConfig(nonholonomic_yaw_std=-1.0)


def test_the_no_side_slip_constraint_also_holds_the_camera_imu_filter() -> None:
    """``nonholonomic_std`` needs no GNSS: without GNSS messages the published (camera + IMU) filter, and with
    them the camera + IMU filter beside the GNSS-aided one (``T_ck_ck1_vio``), keep a pose net that points
    sideways from steering the vehicle's velocity off its own x axis. (Until 2026-12-24 the constraint acted on
    the GNSS-aided filter only.)"""
    traj = SinusoidTrajectory(v_w0=np.array([8.0, 0.0, 0.0]), amp_p=np.array([0.5, 0.0, 0.0]), amp_r=np.zeros(3))
    sim = simulate(n_frames=30, speed=8.0, traj=traj)
    step = float(np.linalg.norm(sim.T_ck_ck1[1][:3, 3]))
    sideways = np.array([0.1 * step, 0.0, 0.0])  # camera x = right
    err: dict[tuple[str, float | None], float] = {}
    for nh in (None, 0.1):
        for gnss in (False, True):
            cfg = EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0, nonholonomic_std=nh,
                                  baselines=gnss)
            res = feed_stream(Estimator(cfg, model=StubModel(sim, pose_bias=sideways)), sim,
                              gnss=_gnss_epochs(sim) if gnss else [])
            fused = [(k, r) for k, r in enumerate(res) if not r.flags.initialising and not r.flags.vision_only]
            assert len(fused) >= 10
            assert all(r.flags.gnss_aided == gnss for _, r in fused)
            T = [r.T_ck_ck1_vio if gnss else r.T_ck_ck1 for _, r in fused]
            assert all(np.isfinite(t).all() for t in T)
            err[("gnss" if gnss else "none", nh)] = float(np.mean(
                [abs(t[0, 3] - sim.T_ck_ck1[k][0, 3]) for t, (k, _) in zip(T, fused, strict=True)]))
    for case in ("none", "gnss"):
        assert err[(case, None)] > 0.05 * step, err  # the net's sideways direction, followed
        assert err[(case, 0.1)] < 0.25 * err[(case, None)], err


def test_the_constraints_vertical_sigmas_tighten_only_their_filters_vertical_covariance() -> None:
    """``nonholonomic_vertical_std`` / ``gnss_nonholonomic_vertical_std``: the constraint's vertical axis takes its
    own 1-sigma, the GNSS-aided filter's its own again. The filter's vertical covariance shrinks, the sideways one
    stays; the GNSS-aided one's setting leaves the camera + IMU filter beside it and a drive without GNSS untouched
    (the online scale and the pose net's innovation-matched noise off: both are learned from the GNSS-aided filter
    and handed to the other one too)."""
    traj = SinusoidTrajectory(v_w0=np.array([8.0, 0.0, 0.0]), amp_p=np.array([0.5, 0.0, 0.1]), amp_r=np.zeros(3))
    sim = simulate(n_frames=30, speed=8.0, traj=traj)
    base = EstimatorConfig(T_cb=T_CB).T_base_imu
    R_base_c = base[:3, :3] @ T_CB[:3, :3].T

    def run(gnss: bool, **sigmas: float) -> list:  # type: ignore[type-arg]
        cfg = EstimatorConfig(T_cb=T_CB, precision="fp32", align_window_s=1.0, nonholonomic_std=0.1, baselines=gnss,
                              online_scale="off", pose_noise_adapt=False, **sigmas)
        return feed_stream(Estimator(cfg, model=StubModel(sim)), sim, gnss=_gnss_epochs(sim) if gnss else [])

    def ratios(wide: list, tight: list, frames: list[int]) -> tuple[float, float]:  # type: ignore[type-arg]
        vert, side = [], []
        for k in frames:  # the translation covariance in base_link axes
            cw = R_base_c @ wide[k].cov_ck_ck1[3:, 3:] @ R_base_c.T
            ct = R_base_c @ tight[k].cov_ck_ck1[3:, 3:] @ R_base_c.T
            vert.append(ct[2, 2] / cw[2, 2])
            side.append(ct[1, 1] / cw[1, 1])
        return float(np.median(vert)), float(np.median(side))

    wide, tight = run(True), run(True, gnss_nonholonomic_vertical_std=0.02)
    fused = [k for k, r in enumerate(wide) if not r.flags.initialising and r.flags.gnss_aided]
    assert len(fused) >= 10
    for k in fused:
        np.testing.assert_array_equal(tight[k].T_ck_ck1_vio, wide[k].T_ck_ck1_vio)
        np.testing.assert_array_equal(tight[k].cov_ck_ck1_vio, wide[k].cov_ck_ck1_vio)
    vert, side = ratios(wide, tight, fused)
    assert vert < 0.8 and 0.9 < side < 1.1, (vert, side)
    plain, gnss_only = run(False), run(False, gnss_nonholonomic_vertical_std=0.02)
    for a, b in zip(plain, gnss_only, strict=True):
        np.testing.assert_array_equal(a.T_ck_ck1, b.T_ck_ck1)
        np.testing.assert_array_equal(a.cov_ck_ck1, b.cov_ck_ck1)
    tight_vio = run(False, nonholonomic_vertical_std=0.02)
    fused = [k for k, r in enumerate(plain) if not r.flags.initialising and not r.flags.vision_only]
    vert, side = ratios(plain, tight_vio, fused)
    assert vert < 0.8 and 0.9 < side < 1.1, (vert, side)
    for name in ("nonholonomic_vertical_std", "gnss_nonholonomic_vertical_std"):
        with pytest.raises(EstimatorConfigError, match="needs nonholonomic_std"):
            EstimatorConfig(**{name: 0.04}).validate()
        with pytest.raises(EstimatorConfigError, match=name):
            EstimatorConfig(nonholonomic_std=0.1, **{name: -0.1}).validate()
