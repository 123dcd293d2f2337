"""EstimatorConfig validation and dict round trip."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.estimator import EstimatorConfig, EstimatorConfigError
from dynadepth_core.estimator.inference import resolve_precision
from dynadepth_core.imu.types import ImuNoise
from tests.core.estimator.sim import T_CB


def test_round_trip_and_unknown_keys() -> None:
    cfg = EstimatorConfig(T_cb=T_CB, time_offset_ns=-2_000_000, input_size=(96, 320),
                          imu_noise=ImuNoise(gyro_noise=1e-3))
    back = EstimatorConfig.from_dict(cfg.to_dict())
    np.testing.assert_array_equal(back.T_cb, T_CB)
    assert back.input_size == (96, 320) and back.time_offset_ns == -2_000_000
    assert back.imu_noise.gyro_noise == 1e-3
    with pytest.raises(EstimatorConfigError, match=r"unknown estimator option\(s\) \['presicion'\]"):
        EstimatorConfig.from_dict({"presicion": "bf16"})
    with pytest.raises(EstimatorConfigError, match="unknown imu_noise key"):
        EstimatorConfig.from_dict({"imu_noise": {"gyro": 1.0}})
    assert EstimatorConfig.from_dict({"input_size": [0, 0]}).input_size is None


def test_numbers_written_as_yaml_text_are_read_as_numbers() -> None:
    """PyYAML (YAML 1.1, as ROS parameter files) reads ``1e-4`` without a dot as text: such a value is
    taken as the number, and text that is no number names the field instead of failing in the filter."""
    import yaml

    loaded = yaml.safe_load("p0_bias_accel_var: 1e-4\nnis_gate: 2e1\npose_noise_warmup: 1e1\n")
    assert isinstance(loaded["p0_bias_accel_var"], str)  # the pitfall itself
    cfg = EstimatorConfig.from_dict(loaded)
    assert cfg.p0_bias_accel_var == 1e-4 and cfg.nis_gate == 20.0
    assert cfg.pose_noise_warmup == 10 and isinstance(cfg.pose_noise_warmup, int)
    with pytest.raises(EstimatorConfigError, match="unmodelled_accel must be a number, got the text 'fast'"):
        EstimatorConfig(unmodelled_accel="fast")  # type: ignore[arg-type]


def test_invalid_values_name_the_field() -> None:
    with pytest.raises(EstimatorConfigError, match="precision must be one of"):
        EstimatorConfig(precision="int8")
    bad = T_CB.copy()
    bad[0, 0] = 2.0
    with pytest.raises(EstimatorConfigError, match="T_cb must be a rigid transform"):
        EstimatorConfig(T_cb=bad)
    with pytest.raises(EstimatorConfigError, match="multiples of 32"):
        EstimatorConfig(input_size=(100, 320))
    with pytest.raises(EstimatorConfigError, match="frame_wait_timeout_s must be a positive"):
        EstimatorConfig(frame_wait_timeout_s=0.0)


def test_precision_resolution_on_cpu() -> None:
    import torch

    cpu = torch.device("cpu")
    assert resolve_precision("fp32", cpu) == torch.float32
    assert resolve_precision("bf16", cpu) == torch.bfloat16
    assert resolve_precision("auto", cpu) in (torch.bfloat16, torch.float32)
    with pytest.raises(EstimatorConfigError, match="fp16' needs device 'cuda'"):
        resolve_precision("fp16", cpu)
