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
