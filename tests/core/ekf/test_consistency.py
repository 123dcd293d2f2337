"""Monte Carlo consistency of the per-pair EKF (issue #3 check 3): NEES in the chi-square band,
and the fused pose more accurate than both the IMU-only prior and the measurement."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.ekf import EkfConfig, fuse_interval
from dynadepth_core.imu import ImuNoise
from tests.core.ekf.ekf_sim import chi2_band, log_so3, nees, pose_error, simulate_intervals

# IMU and pose-measurement noise of comparable size, so fusion must matter: over 0.1 s the IMU
# prior has ~1e-3 rad / ~1e-2 m error (gyro noise, velocity uncertainty), the measurement too.
NOISE = ImuNoise(gyro_noise=3e-3, accel_noise=2e-2, gyro_bias_rw=1e-4, accel_bias_rw=1e-3)
CONFIG = EkfConfig(var_vel=1e-2, var_grav=1e-4, var_bias_gyro=1e-8, var_bias_accel=1e-3)
N_INTERVALS = 256


@pytest.fixture(scope="module")
def mc() -> dict[str, np.ndarray]:
    sim = simulate_intervals(N_INTERVALS, np.random.default_rng(1234), NOISE, CONFIG, std_rot=1e-3, std_pos=1e-2)
    res = fuse_interval(
        sim.interval, sim.T_cb, sim.v_ck, sim.g_ck, sim.meas_phi, sim.meas_p, sim.meas_cov, NOISE, config=CONFIG
    )
    true_xi = np.concatenate((log_so3(sim.true_T_ck_ck1[:, :3, :3]), sim.true_T_ck_ck1[:, :3, 3]), 1)
    err_meas = true_xi - torch.cat((sim.meas_phi, sim.meas_p), 1).numpy()
    err_fused = pose_error(res.T_ck_ck1, sim.true_T_ck_ck1)
    err_prior = pose_error(res.T_ck_ck1_prior, sim.true_T_ck_ck1)
    return {
        "err_fused": err_fused,
        "err_prior": err_prior,
        "err_meas": err_meas,
        "nees_fused": nees(err_fused, res.cov_pose),
        "nees_prior": nees(err_prior, res.cov_pose_prior),
        "nis": res.nis.numpy(),
        "gain": res.gain_norm.numpy(),
        "err_v": res.v_ck1.numpy() - sim.true_v_ck1,
        "cov_v": res.P_next[:, 6:9, 6:9].numpy(),
        "err_v_given": sim.v_ck.numpy() - sim.true_v_ck,
    }


def test_fused_nees_in_chi2_band(mc: dict[str, np.ndarray]) -> None:
    lo, hi = chi2_band(6, N_INTERVALS)
    assert lo < mc["nees_fused"].mean() < hi, (mc["nees_fused"].mean(), lo, hi)
    assert lo < mc["nees_prior"].mean() < hi, (mc["nees_prior"].mean(), lo, hi)


def test_nis_in_chi2_band(mc: dict[str, np.ndarray]) -> None:
    lo, hi = chi2_band(6, N_INTERVALS)
    assert lo < mc["nis"].mean() < hi


def test_velocity_nees_in_chi2_band(mc: dict[str, np.ndarray]) -> None:
    lo, hi = chi2_band(3, N_INTERVALS)
    err, cov = mc["err_v"], mc["cov_v"]
    v_nees = np.einsum("bi,bi->b", err, np.linalg.solve(cov, err[..., None])[..., 0])
    assert lo < v_nees.mean() < hi


@pytest.mark.parametrize(("block", "name"), [(slice(0, 3), "rotation"), (slice(3, 6), "translation")])
def test_fused_more_accurate_than_prior_and_measurement(mc: dict[str, np.ndarray], block: slice, name: str) -> None:
    def rms(e: np.ndarray) -> float:
        return float(np.sqrt((e[:, block] ** 2).mean()))

    fused, prior, meas = rms(mc["err_fused"]), rms(mc["err_prior"]), rms(mc["err_meas"])
    # Comparable noise on both sides: the fused error is clearly below either (ideal 1/sqrt(2)).
    assert fused < 0.9 * prior, (name, fused, prior)
    assert fused < 0.9 * meas, (name, fused, meas)


def test_gain_demonstrably_fuses(mc: dict[str, np.ndarray]) -> None:
    # DESIGN.md pitfall 5: the original gain was ~1e-4. Equal-sized uncertainties give ~0.5.
    assert 0.3 < float(np.median(mc["gain"])) < 0.7
    assert float(mc["gain"].min()) > 0.1


def test_update_improves_velocity(mc: dict[str, np.ndarray]) -> None:
    # The position measurement observes v through the p-v correlation of the prior.
    rms_after = float(np.sqrt((mc["err_v"] ** 2).mean()))
    rms_given = float(np.sqrt((mc["err_v_given"] ** 2).mean()))
    assert rms_after < 0.9 * rms_given
