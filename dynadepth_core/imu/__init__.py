"""IMU: shared records, interval slicing, preintegration, camera-centric motion, a simulated IMU."""

from dynadepth_core.imu.config import load_imu_noise
from dynadepth_core.imu.errors import ImuError
from dynadepth_core.imu.interval import slice_interval, stack_intervals
from dynadepth_core.imu.motion import camera_centric_motion
from dynadepth_core.imu.preintegration import Preintegration, preintegrate, preintegrate_interval
from dynadepth_core.imu.simulate import (
    ConstantRateTrajectory,
    ImuSamples,
    SinusoidTrajectory,
    exact_preintegration,
    imu_from_trajectory,
    sample_stamps_ns,
)
from dynadepth_core.imu.types import ImuInterval, ImuNoise, TrajectoryState

__all__ = [
    "ConstantRateTrajectory",
    "ImuError",
    "ImuInterval",
    "ImuNoise",
    "ImuSamples",
    "Preintegration",
    "SinusoidTrajectory",
    "TrajectoryState",
    "camera_centric_motion",
    "exact_preintegration",
    "imu_from_trajectory",
    "load_imu_noise",
    "preintegrate",
    "preintegrate_interval",
    "sample_stamps_ns",
    "slice_interval",
    "stack_intervals",
]
