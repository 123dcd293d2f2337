"""Run-time initialisation (estimator.vi_init): Monte-Carlo consistency of the alignment-started
filter state on a known trajectory with a noisy IMU and noisy pose-net measurements."""

from __future__ import annotations

import numpy as np
from scipy.special import gammaincinv

from dynadepth_core.estimator.vi_init import AlignmentWindow
from dynadepth_core.imu import ImuNoise, SinusoidTrajectory, imu_from_trajectory, sample_stamps_ns
from dynadepth_core.imu.simulate import GRAVITY_W
from tests.core.estimator.sim import T_CB, inv

NOISE = ImuNoise(1e-3, 1e-2, 1e-5, 1e-4)
SIGMA_T = 0.02  # pose-net translation 1-sigma [m] per interval
SIGMA_R = 1e-3  # rad


def _run(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One drive: returns (v error (3,), its covariance (3,3), g error (3,), its covariance (3,3))."""
    rng = np.random.default_rng(seed)
    traj = SinusoidTrajectory(v_w0=np.array([6.0, 0.0, 0.0]), amp_p=np.array([1.0, 0.6, 0.1]),
                              freq_p=np.array([0.3, 0.4, 0.6]), phase_p=rng.uniform(0, 6, 3))
    t0 = 1_000_000_000
    frames = t0 + np.arange(11) * 100_000_000
    imu_ns = sample_stamps_ns(t0 - 50_000_000, int(frames[-1]) + 50_000_000, 200.0)
    imu = imu_from_trajectory(traj.state((imu_ns - t0) * 1e-9), NOISE, rng, stamp_offset_ns=t0)
    st = traj.state((frames - t0) * 1e-9)
    T_wb = np.tile(np.eye(4), (11, 1, 1))
    T_wb[:, :3, :3], T_wb[:, :3, 3] = st.R_wb, st.p_wb
    T_wc = T_wb @ inv(T_CB)
    win = AlignmentWindow(T_CB, NOISE, window_s=1.0, fix_scale=1.0)
    cov = np.diag([SIGMA_R**2] * 3 + [SIGMA_T**2] * 3)
    out = None
    for k in range(10):
        T = inv(T_wc[k]) @ T_wc[k + 1]
        T[:3, 3] += rng.normal(0, SIGMA_T, 3)
        sel = (imu.stamps_ns >= frames[k] - 10_000_000) & (imu.stamps_ns <= frames[k + 1] + 10_000_000)
        out = win.add(imu.stamps_ns[sel], imu.gyro[sel], imu.accel[sel], int(frames[k]), int(frames[k + 1]), T, cov)
    assert out is not None and out.fixed.ok, None if out is None else out.fixed.reason
    R_cw = (T_wc[10][:3, :3]).T
    v_true = R_cw @ st.v_w[10]
    g_true = R_cw @ GRAVITY_W
    P = out.state.P0
    return out.state.v_ck - v_true, P[6:9, 6:9], out.state.g_ck - g_true, P[9:12, 9:12]


def test_alignment_started_state_is_consistent_monte_carlo() -> None:
    runs = 40
    nees_v, nees_g = [], []
    for seed in range(runs):
        ev, Pv, eg, Pg = _run(seed)
        nees_v.append(float(ev @ np.linalg.solve(Pv, ev)))
        nees_g.append(float(eg @ np.linalg.solve(Pg, eg)))
    # 99 % band of the mean of `runs` chi^2(3) draws; the velocity covariance is scaled by the
    # residual (never below the stated noise), so it may be a little conservative, never 2x optimistic.
    lo, hi = (float(2.0 * gammaincinv(1.5 * runs, q)) / runs for q in (0.005, 0.995))
    assert 0.4 * lo < np.mean(nees_v) < hi, (np.mean(nees_v), lo, hi)
    # gravity: rank-2 covariance on the sphere + floor; its NEES must not be optimistic
    assert np.mean(nees_g) < hi


def _smoothing_errors(seed: int, smooth_min: int) -> tuple[list[float], list[float], list[bool]]:
    """One 2-s window at 10 Hz: per interval, the error [m] of the raw noisy visual translation and of the
    window's smoothed newest translation (nan when there is none), and whether one was there."""
    rng = np.random.default_rng(100 + seed)
    traj = SinusoidTrajectory(v_w0=np.array([8.0, 0.0, 0.0]), amp_p=np.array([1.0, 0.6, 0.1]),
                              freq_p=np.array([0.3, 0.4, 0.6]), phase_p=rng.uniform(0, 6, 3))
    t0, n = 1_000_000_000, 20
    frames = t0 + np.arange(n + 1) * 100_000_000
    imu_ns = sample_stamps_ns(t0 - 50_000_000, int(frames[-1]) + 50_000_000, 200.0)
    imu = imu_from_trajectory(traj.state((imu_ns - t0) * 1e-9), NOISE, rng, stamp_offset_ns=t0)
    st = traj.state((frames - t0) * 1e-9)
    T_wb = np.tile(np.eye(4), (n + 1, 1, 1))
    T_wb[:, :3, :3], T_wb[:, :3, 3] = st.R_wb, st.p_wb
    T_wc = T_wb @ inv(T_CB)
    win = AlignmentWindow(T_CB, NOISE, window_s=2.0, fix_scale=1.0, smooth_min_intervals=smooth_min)
    sigma_t = 0.05
    cov = np.diag([SIGMA_R**2] * 3 + [sigma_t**2] * 3)
    raw, smoothed, present = [], [], []
    for k in range(n):
        T_true = inv(T_wc[k]) @ T_wc[k + 1]
        T = T_true.copy()
        T[:3, 3] += rng.normal(0, sigma_t, 3)
        sel = (imu.stamps_ns >= frames[k] - 10_000_000) & (imu.stamps_ns <= frames[k + 1] + 10_000_000)
        win.add(imu.stamps_ns[sel], imu.gyro[sel], imu.accel[sel], int(frames[k]), int(frames[k + 1]), T, cov)
        raw.append(float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])))
        p = win.newest_translation
        present.append(p is not None)
        smoothed.append(float(np.linalg.norm(p - T_true[:3, 3])) if p is not None else float("nan"))
    return raw, smoothed, present


def test_the_window_so_far_smooths_the_newest_translation_through_the_imu() -> None:
    """``smooth_min_intervals``: while the alignment window fills, the newest interval's translation from a
    solve of the intervals so far (past frames only) errs less than the visual translation itself, more so
    as the window grows; off (0) it is never there."""
    raw, smoothed = [], []
    for seed in range(12):
        r, s, present = _smoothing_errors(seed, 4)
        assert present == [k >= 3 for k in range(20)]  # from the 4th interval on, including the last solve's
        raw.append(r)
        smoothed.append(s)
    raw_a, sm_a = np.array(raw), np.array(smoothed)
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    early, late = slice(3, 8), slice(12, 20)
    assert rms(sm_a[:, late]) < 0.6 * rms(raw_a[:, late]), (rms(sm_a[:, late]), rms(raw_a[:, late]))
    assert rms(sm_a[:, late]) < rms(sm_a[:, early]) < rms(raw_a[:, early])
    _, s_off, present_off = _smoothing_errors(0, 0)
    assert not any(present_off) and np.isnan(s_off).all()
