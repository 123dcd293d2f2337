"""The simulated IMU: measurement model, noise level, bias random walk, analytic kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.imu import ConstantRateTrajectory, ImuError, ImuNoise, SinusoidTrajectory, imu_from_trajectory
from dynadepth_core.imu.simulate import sample_stamps_ns


def test_resting_imu_reads_gravity_up() -> None:
    still = ConstantRateTrajectory(omega_b=np.zeros(3), a_w=np.zeros(3), v_w0=np.zeros(3))
    imu = imu_from_trajectory(still.state(np.linspace(0, 1, 11)))
    assert np.allclose(imu.accel, [0.0, 0.0, 9.80665]) and np.allclose(imu.gyro, 0.0)
    assert imu.stamps_ns.dtype == np.int64 and imu.stamps_ns[-1] == 1_000_000_000
    # Rolled 90 deg about x so that the body's +y axis points up: the reading moves to +y.
    R_wb0 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # body y -> world z
    rolled = ConstantRateTrajectory(omega_b=np.zeros(3), a_w=np.zeros(3), v_w0=np.zeros(3), R_wb0=R_wb0)
    assert np.allclose(imu_from_trajectory(rolled.state(np.zeros(1))).accel, [[0.0, 9.80665, 0.0]])


def test_noise_std_and_bias_walk() -> None:
    noise = ImuNoise(gyro_noise=1e-3, accel_noise=2e-2, gyro_bias_rw=1e-3, accel_bias_rw=1e-2)
    still = ConstantRateTrajectory(omega_b=np.zeros(3), a_w=np.zeros(3), v_w0=np.zeros(3))
    stamps = sample_stamps_ns(0, 20_000_000_000, 400.0)  # 20 s at 400 Hz
    imu = imu_from_trajectory(still.state(stamps * 1e-9), noise, np.random.default_rng(7), bias_gyro0=np.ones(3))
    white_g = imu.gyro - imu.bias_gyro
    white_a = imu.accel - imu.bias_accel - [0.0, 0.0, 9.80665]
    assert white_g.std() == pytest.approx(1e-3 * np.sqrt(400.0), rel=0.03)
    assert white_a.std() == pytest.approx(2e-2 * np.sqrt(400.0), rel=0.03)
    assert np.allclose(imu.bias_gyro[0], 1.0)
    # Bias increments over 1 s have std rw * sqrt(1 s).
    steps = np.diff(imu.bias_accel[::400], axis=0)
    assert steps.std() == pytest.approx(1e-2, rel=0.15)
    with pytest.raises(ImuError, match="rng"):
        imu_from_trajectory(still.state(stamps[:10] * 1e-9), noise)


def test_sinusoid_rates_are_derivatives() -> None:
    traj = SinusoidTrajectory()
    h = 1e-6
    s = traj.state(np.array([0.3 - h, 0.3, 0.3 + h]))
    assert np.allclose((s.p_wb[2] - s.p_wb[0]) / (2 * h), s.v_w[1], atol=1e-6)
    assert np.allclose((s.v_w[2] - s.v_w[0]) / (2 * h), s.a_w[1], atol=1e-6)
    dR = s.R_wb[1].T @ (s.R_wb[2] - s.R_wb[0]) / (2 * h)  # ~ omega_b^
    assert np.allclose([dR[2, 1], dR[0, 2], dR[1, 0]], s.omega_b[1], atol=1e-6)
    assert np.allclose(dR + dR.T, 0.0, atol=1e-6)
