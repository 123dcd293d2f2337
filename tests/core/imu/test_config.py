"""The reference IMU noise YAML files and their loader."""

from __future__ import annotations

from pathlib import Path

import pytest

from dynadepth_core.errors import ConfigError
from dynadepth_core.imu import ImuNoise, load_imu_noise


def test_shipped_files_load(repo_root: Path) -> None:
    synthetic = load_imu_noise(repo_root / "config" / "imu_synthetic.yaml")
    assert synthetic == ImuNoise()
    oxts = load_imu_noise(repo_root / "config" / "imu_oxts_rt3003.yaml")
    assert oxts.gyro_noise**2 == pytest.approx(1e-7, rel=1e-3)
    assert oxts.accel_noise**2 == pytest.approx(1e-2, rel=1e-3)


def test_bad_files_are_named(tmp_path: Path) -> None:
    path = tmp_path / "imu.yaml"
    path.write_text("imu_noise: {gyro_noise: 1e-3, accel_noise: 1e-2, gyro_bias_rw: 0, accel_bias: 1}\n")
    with pytest.raises(ConfigError, match=r"imu.yaml: .*unknown \['accel_bias'\], missing \['accel_bias_rw'\]"):
        load_imu_noise(path)
    path.write_text("gyro_noise: -1\naccel_noise: 1\ngyro_bias_rw: 0\naccel_bias_rw: 0\n")
    with pytest.raises(ConfigError, match="gyro_noise must be a non-negative number"):
        load_imu_noise(path)
    with pytest.raises(ConfigError, match="cannot read IMU noise file"):
        load_imu_noise(tmp_path / "missing.yaml")
