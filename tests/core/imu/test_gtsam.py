"""``scheme="euler"`` against GTSAM's PreintegratedImuMeasurements (issue #3 item 2)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.imu import ImuNoise, preintegrate

gtsam = pytest.importorskip("gtsam")

NOISE = ImuNoise(gyro_noise=1.7e-3, accel_noise=2.0e-2, gyro_bias_rw=0.0, accel_bias_rw=0.0)
BIAS_GYRO = np.array([0.01, -0.02, 0.015])
BIAS_ACCEL = np.array([0.1, -0.05, 0.2])


def _gtsam_params():  # type: ignore[no-untyped-def]
    # Zero gravity: the preintegrated deltas do not depend on GTSAM's n-frame convention.
    params = gtsam.PreintegrationParams.MakeSharedU(0.0)
    # GTSAM takes continuous-time covariances (density^2) and discretises with 1/dt itself.
    params.setGyroscopeCovariance(NOISE.gyro_noise**2 * np.eye(3))
    params.setAccelerometerCovariance(NOISE.accel_noise**2 * np.eye(3))
    params.setIntegrationCovariance(np.zeros((3, 3)))
    return params


def _gtsam_run(gyro: np.ndarray, accel: np.ndarray, dt: float, bg: np.ndarray, ba: np.ndarray):  # type: ignore[no-untyped-def]
    pim = gtsam.PreintegratedImuMeasurements(_gtsam_params(), gtsam.imuBias.ConstantBias(ba, bg))
    for i in range(gyro.shape[0] - 1):  # sample i held over [t_i, t_i+1], like scheme="euler"
        pim.integrateMeasurement(accel[i], gyro[i], dt)
    return pim


def _samples(rate: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = round(0.1 * rate) + 1  # a 0.1 s interval
    stamps = (np.arange(n) * round(1e9 / rate)).astype(np.int64)
    gyro = rng.normal(0.0, 0.4, (n, 3))
    accel = rng.normal(0.0, 1.5, (n, 3)) + np.array([0.0, 0.0, 9.81])
    return stamps, gyro, accel


@pytest.mark.parametrize("rate", [100.0, 200.0, 400.0])
def test_euler_matches_gtsam(rate: float) -> None:
    rng = np.random.default_rng(int(rate))
    stamps, gyro, accel = _samples(rate, rng)
    dt = (stamps[1] - stamps[0]) * 1e-9
    pre = preintegrate(
        stamps, gyro, accel, int(stamps[0]), int(stamps[-1]),
        torch.as_tensor(BIAS_GYRO), torch.as_tensor(BIAS_ACCEL), NOISE, scheme="euler",
    )
    pim = _gtsam_run(gyro, accel, dt, BIAS_GYRO, BIAS_ACCEL)
    assert np.abs(pim.deltaRij().matrix() - pre.delta_R.numpy()).max() < 5e-5
    assert np.abs(pim.deltaPij() - pre.alpha.numpy()).max() < 5e-5
    assert np.abs(pim.deltaVij() - pre.beta.numpy()).max() < 5e-5
    assert pim.deltaTij() == pytest.approx(pre.dt.item(), abs=1e-12)

    # GTSAM's preintMeasCov is ordered [rot, pos, vel], like ours.
    cov_gtsam = pim.preintMeasCov()
    cov = pre.cov.numpy()
    assert np.linalg.norm(cov - cov_gtsam) / np.linalg.norm(cov_gtsam) < 0.02
    diag_g, diag = np.diag(cov_gtsam), np.diag(cov)
    assert np.all(np.abs(diag / diag_g - 1) < 0.02)

    # Bias Jacobians: central differences of GTSAM's own integration (rotation in the right tangent).
    eps = 1e-6
    jac_gtsam = np.zeros((9, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        plus = _gtsam_run(gyro, accel, dt, BIAS_GYRO + d[:3], BIAS_ACCEL + d[3:])
        minus = _gtsam_run(gyro, accel, dt, BIAS_GYRO - d[:3], BIAS_ACCEL - d[3:])
        jac_gtsam[0:3, k] = gtsam.Rot3.Logmap(minus.deltaRij().between(plus.deltaRij())) / (2 * eps)
        jac_gtsam[3:6, k] = (plus.deltaPij() - minus.deltaPij()) / (2 * eps)
        jac_gtsam[6:9, k] = (plus.deltaVij() - minus.deltaVij()) / (2 * eps)
    ours = np.block(
        [
            [pre.dR_dbg.numpy(), np.zeros((3, 3))],
            [pre.dalpha_dbg.numpy(), pre.dalpha_dba.numpy()],
            [pre.dbeta_dbg.numpy(), pre.dbeta_dba.numpy()],
        ]
    )
    for rows in (slice(0, 3), slice(3, 6), slice(6, 9)):
        for cols in (slice(0, 3), slice(3, 6)):
            ref = jac_gtsam[rows, cols]
            if np.abs(ref).max() < 1e-9:  # rotation does not depend on the accel bias
                assert np.abs(ours[rows, cols]).max() == 0
                continue
            assert np.linalg.norm(ours[rows, cols] - ref) / np.linalg.norm(ref) < 0.02
