"""Visual-inertial alignment (imu.alignment) on analytic trajectories with a consistent IMU.

Truth: camera poses from the trajectory and the rig's T_cb, preintegration in closed form
(``exact_preintegration``) or integrated from simulated samples, visual translations divided by a
known scale and disturbed by 2 % of the step (issue #18's measured set-up).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from dynadepth_core.imu import ImuNoise, preintegrate_interval, slice_interval
from dynadepth_core.imu.alignment import align_visual_inertial
from dynadepth_core.imu.errors import ImuError
from dynadepth_core.imu.simulate import (
    GRAVITY_W,
    SinusoidTrajectory,
    exact_preintegration,
    imu_from_trajectory,
    sample_stamps_ns,
)

G = 9.80665


def rig() -> np.ndarray:
    """T_cb: body x forward / z up -> optical (z forward, y down), with a lever arm."""
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]
    T[:3, 3] = [0.05, -0.1, 0.2]
    return T


def handheld() -> SinusoidTrajectory:
    """EuRoC-like 6-DoF motion: slow drift, ~0.3 m / 0.3 rad sways at ~1 Hz."""
    return SinusoidTrajectory(
        v_w0=np.array([0.3, 0.1, 0.0]), amp_p=np.array([0.4, 0.3, 0.25]), freq_p=np.array([0.9, 0.7, 1.1]),
        amp_r=np.array([0.3, 0.25, 0.4]), freq_r=np.array([0.6, 0.8, 0.5]),
    )


def car() -> SinusoidTrajectory:
    """9 m/s with gentle speed changes and swerves."""
    return SinusoidTrajectory(
        v_w0=np.array([9.0, 0.0, 0.0]), amp_p=np.array([1.0, 0.5, 0.02]), freq_p=np.array([0.1, 0.2, 0.5]),
        amp_r=np.array([0.005, 0.005, 0.05]), freq_r=np.array([0.5, 0.4, 0.2]),
    )


def constant_velocity() -> SinusoidTrajectory:
    return SinusoidTrajectory(v_w0=np.array([9.0, 0.5, 0.0]), amp_p=np.zeros(3), amp_r=np.zeros(3))


def make_clip(
    traj: SinusoidTrajectory, n: int, scale: float, rel_noise: float, seed: int, rate_hz: float = 10.0,
    t0_s: float = 0.3,
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """Inputs of align_visual_inertial for n intervals, the true v_ck (n+1, 3) and g_c0 (3,)."""
    rng = np.random.default_rng(seed)
    T_cb = rig()
    T_bc = np.linalg.inv(T_cb)
    t = t0_s + np.arange(n + 1) / rate_hz
    s = traj.state(t)
    T_wc = []
    for k in range(n + 1):
        T_wb = np.eye(4)
        T_wb[:3, :3], T_wb[:3, 3] = s.R_wb[k], s.p_wb[k]
        T_wc.append(T_wb @ T_bc)
    R, p, cov, dR, al, be = [], [], [], [], [], []
    for k in range(n):
        T = np.linalg.inv(T_wc[k]) @ T_wc[k + 1]
        sig = rel_noise * np.linalg.norm(T[:3, 3]) + 1e-4
        R.append(T[:3, :3])
        p.append((T[:3, 3] + (rng.standard_normal(3) * sig if rel_noise > 0 else 0.0)) / scale)
        C = np.zeros((6, 6))
        C[:3, :3] = 1e-8 * np.eye(3)
        C[3:, 3:] = (sig / scale) ** 2 * np.eye(3)
        cov.append(C)
        e = exact_preintegration(traj, t[k], t[k + 1])
        dR.append(e.delta_R)
        al.append(e.alpha)
        be.append(e.beta)
    v_ck = np.array([T_wc[k][:3, :3].T @ s.v_w[k] for k in range(n + 1)])
    g_c0 = T_wc[0][:3, :3].T @ GRAVITY_W
    kw = dict(R_ck_ck1=np.array(R), p_ck_ck1=np.array(p), delta_R=np.array(dR), alpha=np.array(al),
              beta=np.array(be), dt=np.full(n, 1.0 / rate_hz), T_cb=T_cb, pose_cov=np.array(cov))
    return kw, v_ck, g_c0


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0))))


def test_noise_free_clip_is_recovered_exactly() -> None:
    kw, v, g = make_clip(handheld(), 10, scale=2.0, rel_noise=0.0, seed=0)
    res = align_visual_inertial(**kw)
    assert res.ok, res.reason
    assert res.scale == pytest.approx(2.0, rel=1e-6)
    np.testing.assert_allclose(res.v_ck, v, atol=1e-6)
    np.testing.assert_allclose(res.g_c0, g, atol=1e-6)
    assert np.linalg.norm(res.g_c0) == pytest.approx(G, rel=1e-12)
    assert res.reason == ""


def test_handheld_one_second_with_2_percent_noise_recovers_scale_v_g_and_calibrated_std() -> None:
    errs, stds, vz = [], [], []
    for seed in range(12):
        kw, v, g = make_clip(handheld(), 10, scale=2.0, rel_noise=0.02, seed=seed)
        res = align_visual_inertial(**kw)
        assert res.ok, res.reason
        errs.append(res.scale / 2.0 - 1.0)
        stds.append(res.scale_std / 2.0)
        assert angle_deg(res.g_c0, g) < 2.0
        assert np.abs(res.v_ck - v).max() < 0.15
        # per-frame velocity errors normalised by their covariance (3 dof)
        vz.extend(float((res.v_ck[k] - v[k]) @ np.linalg.solve(res.cov_v_ck[k], res.v_ck[k] - v[k]))
                  for k in range(v.shape[0]))
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert rms < 0.03  # issue #18 measured ~1.5 % at 1 s
    assert 0.5 < rms / float(np.mean(stds)) < 2.0  # the reported scale_std means what it says
    assert 0.5 < np.mean(vz) / 3.0 < 2.5


def test_simulated_imu_through_preintegration_gives_the_same_answer() -> None:
    """Conventions end to end: samples -> slice_interval -> preintegrate_interval -> alignment."""
    traj = handheld()
    n, rate = 10, 10.0
    kw, v, g = make_clip(traj, n, scale=1.5, rel_noise=0.0, seed=0)
    t0 = 0.3
    stamps = sample_stamps_ns(0, int(2.0e9), 400.0)
    imu = imu_from_trajectory(traj.state(stamps * 1e-9))
    st, gy, ac = torch.from_numpy(imu.stamps_ns), torch.from_numpy(imu.gyro), torch.from_numpy(imu.accel)
    pres = [preintegrate_interval(slice_interval(st, gy, ac, round((t0 + k / rate) * 1e9),
                                                 round((t0 + (k + 1) / rate) * 1e9)))
            for k in range(n)]
    kw.update(delta_R=np.stack([p.delta_R.reshape(3, 3).numpy() for p in pres]),
              alpha=np.stack([p.alpha.reshape(3).numpy() for p in pres]),
              beta=np.stack([p.beta.reshape(3).numpy() for p in pres]),
              imu_cov=np.stack([p.cov.reshape(9, 9).numpy() for p in pres]))
    res = align_visual_inertial(**kw)
    assert res.ok, res.reason
    assert res.scale == pytest.approx(1.5, rel=2e-3)
    np.testing.assert_allclose(res.v_ck, v, atol=5e-3)
    assert angle_deg(res.g_c0, g) < 0.1


def test_constant_velocity_is_reported_ill_conditioned() -> None:
    for noise in (0.0, 0.02):
        kw, _, _ = make_clip(constant_velocity(), 10, scale=2.0, rel_noise=noise, seed=3)
        res = align_visual_inertial(**kw)
        assert not res.ok
        assert "ill-conditioned" in res.reason and "fix_scale" in res.reason
        assert res.condition < 1.0


def test_fix_scale_on_car_motion_gives_velocity_and_gravity() -> None:
    for seed in range(4):
        kw, v, g = make_clip(car(), 10, scale=1.0, rel_noise=0.02, seed=seed)
        free = align_visual_inertial(**kw)
        assert not free.ok  # 1 s of car motion: scale not observable (issue #18)
        fixed = align_visual_inertial(**kw, fix_scale=1.0, min_condition=5.0)
        assert fixed.ok, fixed.reason
        assert fixed.scale == 1.0 and fixed.scale_std == 0.0
        g_std_rad = np.sqrt(np.trace(fixed.cov_g_c0)) / G
        assert angle_deg(fixed.g_c0, g) < min(3.0, np.degrees(4.0 * g_std_rad))
        assert np.abs(fixed.v_ck - v).max() < 0.25
        assert np.linalg.norm(fixed.v_ck[0] - v[0]) < 3.0 * np.sqrt(np.trace(fixed.cov_v_ck[0])) + 1e-3


def test_car_four_seconds_scale_does_not_collapse_toward_zero() -> None:
    """The regress-visual-on-IMU form is not attenuated (the classic form collapsed to ~0.76 at 4 s)."""
    errs = []
    for seed in range(6):
        kw, _, _ = make_clip(car(), 40, scale=1.0, rel_noise=0.02, seed=seed)
        errs.append(align_visual_inertial(**kw, min_condition=0.0).scale - 1.0)
    assert abs(float(np.mean(errs))) < 0.08
    assert float(np.sqrt(np.mean(np.square(errs)))) < 0.25


def test_bad_input_is_a_clear_error() -> None:
    kw, _, _ = make_clip(handheld(), 4, scale=1.0, rel_noise=0.0, seed=0)
    with pytest.raises(ImuError, match=r"p_ck_ck1 must have shape \(4, 3\)"):
        align_visual_inertial(**{**kw, "p_ck_ck1": kw["p_ck_ck1"][:3]})
    bad = kw["alpha"].copy()
    bad[1, 0] = np.nan
    with pytest.raises(ImuError, match="alpha contains NaN"):
        align_visual_inertial(**{**kw, "alpha": bad})
    with pytest.raises(ImuError, match="at least 2 intervals"):
        align_visual_inertial(**{k: (v[:1] if k not in ("T_cb",) else v) for k, v in kw.items()})
    with pytest.raises(ImuError, match="fix_scale must be a positive"):
        align_visual_inertial(**kw, fix_scale=-1.0)


def test_default_weights_without_pose_cov_and_visual_rotations() -> None:
    kw, _, g = make_clip(handheld(), 10, scale=1.0, rel_noise=0.01, seed=5)
    kw["pose_cov"] = None
    res = align_visual_inertial(**kw, rotations="visual", imu_noise=ImuNoise())
    assert res.ok, res.reason
    assert res.scale == pytest.approx(1.0, abs=0.05)
    assert angle_deg(res.g_c0, g) < 2.0


def test_reweighting_recovers_an_overstated_visual_noise_per_axis() -> None:
    """A pose net whose stated translation sigma is 10x its error (the imu mode has no reference to
    calibrate it against): variance-component rounds find the factor per axis (~1/100), the solve
    regains its conditioning and the scale stays right; a correctly stated axis keeps ~1."""
    errs = []
    for seed in range(8):
        kw, _, _ = make_clip(handheld(), 20, scale=2.0, rel_noise=0.02, seed=seed)
        over = kw["pose_cov"].copy()
        over[:, 3:, 3:] *= np.outer([10.0, 10.0, 1.0], [10.0, 10.0, 1.0])  # x, y over-stated 100x in variance
        plain = align_visual_inertial(**{**kw, "pose_cov": over})
        res = align_visual_inertial(**{**kw, "pose_cov": over}, reweight=3)
        assert res.ok, res.reason
        assert res.condition > 2.0 * plain.condition
        f = res.visual_noise_factors
        assert f is not None and 0.002 < f[0] < 0.03 and 0.002 < f[1] < 0.03 and 0.2 < f[2] < 3.0, f
        errs.append(res.scale / 2.0 - 1.0)
    assert float(np.sqrt(np.mean(np.square(errs)))) < 0.03
    assert align_visual_inertial(**make_clip(handheld(), 10, 2.0, 0.02, 0)[0]).visual_noise_factors is None
    with pytest.raises(ImuError, match="reweight"):
        align_visual_inertial(**make_clip(handheld(), 10, 2.0, 0.02, 0)[0], reweight=-1)


def drone(phase: float = 0.0) -> SinusoidTrajectory:
    """EuRoC MAV-like: 1.25 m/s along x with a 0.35 m surge, a 0.7 m weave and a 0.35 m bob (the
    ``synth --motion drone`` ranges), gentle yaw/pitch/roll."""
    return SinusoidTrajectory(
        v_w0=np.array([1.25, 0.0, 0.0]), amp_p=np.array([0.35, 0.7, 0.35]), freq_p=np.array([0.17, 0.25, 0.2]),
        phase_p=np.array([phase, 1.0 + 2 * phase, 2.0 - phase]),
        amp_r=np.array([0.05, 0.05, 0.3]), freq_r=np.array([0.3, 0.25, 0.15]),
    )


def anisotropic_clip(seed: int, aniso: np.ndarray, n: int = 40) -> tuple[dict[str, Any], np.ndarray]:
    """A 4-s drone window whose visual translation is ``aniso`` (per camera axis) times the truth / 2."""
    kw, _, _ = make_clip(drone(0.7 * seed), n, scale=2.0, rel_noise=0.02, seed=seed, t0_s=0.3 + 1.1 * seed)
    kw["p_ck_ck1"] = kw["p_ck_ck1"] * aniso
    kw["pose_cov"][:, 3:, 3:] *= np.outer(aniso, aniso)
    return kw, 2.0 / aniso


def test_axis_scales_find_a_pose_net_that_is_too_long_along_the_track() -> None:
    """The imu mode's failure of issue #18: forward 1.3x, sideways right. One window gives each axis's
    scale with a stated covariance that covers its error; pooled over windows the gains remove the
    anisotropy (ratio z/x within 3 %)."""
    from dynadepth_core.imu.alignment import align_axis_scales, pool_axis_gains

    aniso = np.array([1.0, 1.0, 1.3])
    ests, z2 = [], []
    for seed in range(16):
        kw, truth = anisotropic_clip(seed, aniso)
        iso = align_visual_inertial(**kw)
        est = align_axis_scales(**kw, start=iso)
        assert est.ok, est.reason
        e = np.log(est.scales) - np.log(truth)
        z2.append(float(e @ np.linalg.solve(est.cov_log, e)))
        ests.append(est)
    assert 0.3 < np.mean(z2) / 3.0 < 3.0  # the covariance means what it says
    gains, used = pool_axis_gains(ests)
    assert used == 16
    assert np.prod(gains) == pytest.approx(1.0, rel=1e-9)
    assert gains[2] / gains[0] == pytest.approx(1.0 / 1.3, rel=0.03)
    assert gains[1] / gains[0] == pytest.approx(1.0, rel=0.03)
    # an isotropic net: gains ~1
    iso_ests = []
    for seed in range(16):
        kw, _ = anisotropic_clip(seed, np.ones(3))
        iso_ests.append(align_axis_scales(**kw, start=align_visual_inertial(**kw)))
    gains, _ = pool_axis_gains(iso_ests)
    np.testing.assert_allclose(gains, 1.0, atol=0.03)
    none, used = pool_axis_gains([])
    assert used == 0 and (none == 1.0).all()
