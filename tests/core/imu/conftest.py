"""Fixtures for the IMU tests: simulated streams from analytic trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.imu.simulate import (
    ConstantRateTrajectory,
    ImuSamples,
    SinusoidTrajectory,
    imu_from_trajectory,
    sample_stamps_ns,
)


def simulate(traj: ConstantRateTrajectory | SinusoidTrajectory, rate_hz: float, t_end_s: float = 1.0) -> ImuSamples:
    """Noise-free samples of ``traj`` from 0 to ``t_end_s`` at ``rate_hz``."""
    stamps = sample_stamps_ns(0, int(t_end_s * 1e9), rate_hz)
    return imu_from_trajectory(traj.state(stamps * 1e-9))


@pytest.fixture
def sinusoid() -> SinusoidTrajectory:
    return SinusoidTrajectory()


@pytest.fixture
def constant_rate() -> ConstantRateTrajectory:
    return ConstantRateTrajectory()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
