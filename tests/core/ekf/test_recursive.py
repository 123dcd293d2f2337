"""Recursive mode (the node's filter): consistency over a 60 s drive at 10 Hz camera / 100 Hz IMU."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.stats import chi2

from dynadepth_core.ekf import EkfConfig, RecursiveEkf, carry_state, fuse_interval
from dynadepth_core.imu import ImuNoise
from tests.core.ekf.ekf_sim import SimDrive, chi2_band, nees, pose_error, simulate_drives

NOISE = ImuNoise(gyro_noise=3e-3, accel_noise=2e-2, gyro_bias_rw=1e-4, accel_bias_rw=1e-3)
CONFIG = EkfConfig(var_vel=1e-2, var_grav=1e-4, var_bias_gyro=1e-8, var_bias_accel=1e-3)
RUNS = 4  # independent drives, batched (Bar-Shalom's Monte Carlo NEES test needs several runs)


@pytest.fixture(scope="module")
def drive() -> SimDrive:
    return simulate_drives(RUNS, 60.0, np.random.default_rng(0), NOISE, CONFIG, std_rot=1e-3, std_pos=1e-2)


@pytest.fixture(scope="module")
def run(drive: SimDrive) -> dict[str, np.ndarray]:
    ekf = RecursiveEkf(drive.T_cb, drive.v_ck0, drive.g_ck0, NOISE, CONFIG)
    T, C, V, PV, nis = [], [], [], [], []
    for k, interval in enumerate(drive.intervals):
        r = ekf.step(interval, drive.meas_phi[k], drive.meas_p[k], drive.meas_cov[k])
        T.append(r.T_ck_ck1)
        C.append(r.cov_pose)
        V.append(r.v_ck1)
        PV.append(r.P_next[:, 6:9, 6:9])
        nis.append(r.nis)
    frames = len(T)
    err = pose_error(torch.cat(T), drive.true_T_ck_ck1.reshape(-1, 4, 4))
    err_v = torch.cat(V).numpy() - drive.true_v_ck1.reshape(-1, 3)
    return {
        "nees": nees(err, torch.cat(C)).reshape(frames, RUNS),
        "nees_v": nees(err_v, torch.cat(PV)).reshape(frames, RUNS),
        "nis": torch.stack(nis).numpy(),
        "err_v": err_v.reshape(frames, RUNS, 3),
    }


def test_drive_is_sixty_seconds(drive: SimDrive) -> None:
    assert len(drive.intervals) == 600
    assert tuple(drive.intervals[0].gyro.shape) == (RUNS, 11, 3)


def test_nees_per_frame_in_monte_carlo_band(run: dict[str, np.ndarray]) -> None:
    # Bar-Shalom et al. (2001), Sec. 5.4: at each frame the NEES averaged over the runs is
    # chi^2(6 * RUNS) / RUNS for a consistent filter; 95% of the frames should fall in the band.
    lo, hi = chi2.ppf([0.025, 0.975], 6 * RUNS) / RUNS
    per_frame = run["nees"].mean(1)
    inside = float(((per_frame > lo) & (per_frame < hi)).mean())
    assert inside > 0.88, inside


def test_nees_does_not_drift(run: dict[str, np.ndarray]) -> None:
    # Errors of consecutive frames are correlated (through v), so the time average is checked
    # against a +-10% band rather than an independent-sample chi^2 band; both halves of the drive.
    nees_all = run["nees"]
    assert 5.4 < nees_all.mean() < 6.6
    assert 5.2 < nees_all[:300].mean() < 6.8
    assert 5.2 < nees_all[300:].mean() < 6.8
    assert 2.6 < run["nees_v"].mean() < 3.4


def test_nis_in_chi2_band(run: dict[str, np.ndarray]) -> None:
    # Innovations of a consistent filter are white, so the time-averaged NIS has a chi^2 band.
    lo, hi = chi2_band(6, run["nis"].size)
    assert lo < run["nis"].mean() < hi


def test_velocity_is_tracked(run: dict[str, np.ndarray], drive: SimDrive) -> None:
    initial_std = CONFIG.var_vel**0.5
    rms_last = float(np.sqrt((run["err_v"][-100:] ** 2).mean()))
    assert rms_last < 0.6 * initial_std


def test_step_equals_fuse_and_carry(drive: SimDrive) -> None:
    ekf = RecursiveEkf(drive.T_cb, drive.v_ck0, drive.g_ck0, NOISE, CONFIG)
    v, g, P0, bg, ba = drive.v_ck0, drive.g_ck0, None, None, None
    for k in range(3):
        got = ekf.step(drive.intervals[k], drive.meas_phi[k], drive.meas_p[k], drive.meas_cov[k])
        ref = fuse_interval(drive.intervals[k], drive.T_cb, v, g, drive.meas_phi[k], drive.meas_p[k],
                            drive.meas_cov[k], NOISE, P0=P0, bias_gyro=bg, bias_accel=ba, config=CONFIG)
        assert torch.allclose(got.T_ck_ck1, ref.T_ck_ck1, atol=1e-14)
        P0, v, g, bg, ba = carry_state(ref)
    assert ekf.steps == 3
    assert torch.allclose(ekf.state.P0, P0, atol=1e-16)  # type: ignore[arg-type]


def test_step_without_measurement_is_the_prior(drive: SimDrive) -> None:
    ekf = RecursiveEkf(drive.T_cb, drive.v_ck0, drive.g_ck0, NOISE, CONFIG)
    r = ekf.step(drive.intervals[0])
    assert torch.equal(r.T_ck_ck1, r.T_ck_ck1_prior)
    assert float(r.gain_norm.abs().max()) == 0.0
    assert bool(torch.isnan(r.nis).all())
    assert float(ekf.state.P0[:, :6, :6].abs().max()) == 0.0
    assert float(torch.diagonal(ekf.state.P0[:, 6:9, 6:9], dim1=-2, dim2=-1).min()) > CONFIG.var_vel
