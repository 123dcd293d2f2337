"""Load :class:`ImuNoise` densities from a commented YAML file (``config/imu_*.yaml``)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

from dynadepth_core.errors import ConfigError
from dynadepth_core.files import read_yaml_mapping
from dynadepth_core.imu.types import ImuNoise

__all__ = ["imu_noise_from_dict", "load_imu_noise"]

_KEYS = tuple(f.name for f in fields(ImuNoise))


def imu_noise_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> ImuNoise:
    """:class:`ImuNoise` from a mapping with exactly the keys gyro_noise, accel_noise, gyro_bias_rw,
    accel_bias_rw (or such a mapping under a top-level ``imu_noise`` key); values positive floats."""
    if "imu_noise" in data and isinstance(data["imu_noise"], Mapping):
        data = data["imu_noise"]
    unknown = sorted(set(data) - set(_KEYS))
    missing = sorted(set(_KEYS) - set(data))
    if unknown or missing:
        raise ConfigError(
            f"{source}: IMU noise needs exactly the keys {list(_KEYS)}; unknown {unknown}, missing {missing}"
        )
    values: dict[str, float] = {}
    for key in _KEYS:
        raw = data[key]
        if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw) or raw < 0:
            raise ConfigError(f"{source}: {key} must be a non-negative number (per sqrt(Hz)), got {raw!r}")
        values[key] = float(raw)
    return ImuNoise(**values)


def load_imu_noise(path: str | Path) -> ImuNoise:
    """Read ``path`` (YAML) into :class:`ImuNoise`; raises :class:`ConfigError` with the file name."""
    data = read_yaml_mapping(path, "IMU noise file", ConfigError, "of IMU noise densities", empty_ok=False)
    return imu_noise_from_dict(data, str(path))
