"""Degenerate and invalid inputs: finite results (values and gradients) or a clear EkfError."""

from __future__ import annotations

import pytest
import torch

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.ekf import EkfConfig, EkfError, fuse_interval
from dynadepth_core.imu import ImuInterval, ImuNoise

NOISE = ImuNoise()
ZERO_NOISE = ImuNoise(gyro_noise=0.0, accel_noise=0.0, gyro_bias_rw=0.0, accel_bias_rw=0.0)
ZERO_P = EkfConfig(var_vel=0.0, var_grav=0.0, var_bias_gyro=0.0, var_bias_accel=0.0)


def _resting(batch: int, n: int, dtype: torch.dtype) -> ImuInterval:
    """An IMU at rest, z up: zero rates, specific force +g on z."""
    stamps = (torch.arange(n, dtype=torch.int64) * 10_000_000).expand(batch, n).clone()
    gyro = torch.zeros(batch, n, 3, dtype=dtype)
    accel = torch.zeros(batch, n, 3, dtype=dtype)
    accel[..., 2] = GRAVITY_M_S2
    return ImuInterval(stamps, gyro, accel, torch.ones(batch, n, dtype=torch.bool))


def _inputs(dtype: torch.dtype, cov_scale: float, batch: int = 2) -> dict[str, torch.Tensor]:
    eye6 = torch.eye(6, dtype=dtype).expand(batch, 6, 6)
    return {
        "T_cb": torch.eye(4, dtype=dtype),
        "v_ck": torch.zeros(batch, 3, dtype=dtype),
        "g_ck": torch.tensor([0.0, 0.0, GRAVITY_M_S2], dtype=dtype).expand(batch, 3),
        "meas_phi": torch.zeros(batch, 3, dtype=dtype),
        "meas_p": torch.zeros(batch, 3, dtype=dtype),
        "meas_cov": eye6 * cov_scale,
    }


def _all_finite(res: object) -> bool:
    return all(bool(torch.isfinite(v).all()) for k, v in vars(res).items()
               if k not in ("innovation", "nis") and v is not None)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("cov_scale", [1e-12, 1e-6, 1.0, 1e6, 1e12])
@pytest.mark.parametrize(("noise", "config"), [(NOISE, EkfConfig()), (ZERO_NOISE, ZERO_P)])
def test_zero_motion_any_covariance_is_finite(
    dtype: torch.dtype, cov_scale: float, noise: ImuNoise, config: EkfConfig
) -> None:
    inp = _inputs(dtype, cov_scale)
    inp["meas_p"] = inp["meas_p"].clone().requires_grad_(True)
    res = fuse_interval(_resting(2, 11, dtype), noise=noise, config=config, **inp)  # type: ignore[arg-type]
    assert _all_finite(res)
    assert bool(torch.isfinite(res.nis).all()) and bool(torch.isfinite(res.innovation).all())
    # At rest with a zero measurement the fused motion is the identity.
    assert torch.allclose(res.T_ck_ck1, torch.eye(4, dtype=dtype).expand(2, 4, 4), atol=1e-5)
    (res.T_ck_ck1.sum() + res.cov_pose.sum() + res.v_ck1.sum()).backward()
    assert inp["meas_p"].grad is not None and bool(torch.isfinite(inp["meas_p"].grad).all())
    assert 0.0 <= float(res.gain_norm.max()) <= 1.0 + 1e-4


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gain_limits(dtype: torch.dtype) -> None:
    interval = _resting(1, 11, dtype)
    moved = _inputs(dtype, 1.0, batch=1)
    moved["meas_p"] = torch.tensor([[0.0, 0.0, 0.3]], dtype=dtype)
    trusted = fuse_interval(interval, noise=NOISE, **{**moved, "meas_cov": moved["meas_cov"] * 1e-12})
    ignored = fuse_interval(interval, noise=NOISE, **{**moved, "meas_cov": moved["meas_cov"] * 1e12})
    # A near-exact measurement is taken; a useless one is ignored (the prior is identity).
    assert float(trusted.T_ck_ck1[0, 2, 3]) == pytest.approx(0.3, abs=1e-4)
    assert float(trusted.gain_norm[0]) > 0.99
    assert abs(float(ignored.T_ck_ck1[0, 2, 3])) < 1e-6
    assert float(ignored.gain_norm[0]) < 1e-6


def test_one_sample_interval_is_a_pure_update() -> None:
    interval = _resting(1, 1, torch.float64)
    inp = _inputs(torch.float64, 1e-4, batch=1)
    inp["meas_p"] = torch.tensor([[0.1, 0.0, 0.0]], dtype=torch.float64)
    res = fuse_interval(interval, noise=NOISE, **inp)  # type: ignore[arg-type]
    assert float(res.dt_s[0]) == 0.0
    assert torch.equal(res.T_ck_ck1_prior, torch.eye(4, dtype=torch.float64)[None])
    # Zero prior covariance for the pose (it starts at the extrinsics): the measurement is ignored.
    assert torch.allclose(res.T_ck_ck1, res.T_ck_ck1_prior, atol=1e-12)
    assert float(res.cov_pose.abs().max()) < 1e-12


def test_duplicate_stamps_integrate_nothing() -> None:
    base = _resting(1, 6, torch.float64)
    stamps = torch.cat((base.stamps_ns[:, :3], base.stamps_ns[:, 2:]), 1)  # one duplicate stamp
    dup = ImuInterval(stamps, torch.cat((base.gyro[:, :3], base.gyro[:, 2:]), 1),
                      torch.cat((base.accel[:, :3], base.accel[:, 2:]), 1), torch.ones(1, 7, dtype=torch.bool))
    inp = _inputs(torch.float64, 1e-2, batch=1)
    a = fuse_interval(base, noise=NOISE, **inp)  # type: ignore[arg-type]
    b = fuse_interval(dup, noise=NOISE, **inp)  # type: ignore[arg-type]
    assert torch.allclose(a.P, b.P, atol=1e-15, rtol=1e-12)


def test_nan_measurement_raises() -> None:
    inp = _inputs(torch.float64, 1.0)
    inp["meas_cov"] = inp["meas_cov"].clone()
    inp["meas_cov"][1, 2, 2] = float("nan")
    with pytest.raises(EkfError, match="meas_cov contains NaN"):
        fuse_interval(_resting(2, 5, torch.float64), noise=NOISE, **inp)  # type: ignore[arg-type]


def test_nan_imu_raises() -> None:
    interval = _resting(2, 5, torch.float64)
    interval.gyro[0, 3, 1] = float("inf")
    with pytest.raises(EkfError, match=r"interval\.gyro contains NaN or inf"):
        fuse_interval(interval, noise=NOISE, **_inputs(torch.float64, 1.0))  # type: ignore[arg-type]


def test_wrong_shapes_raise() -> None:
    inp = _inputs(torch.float64, 1.0)
    with pytest.raises(EkfError, match=r"meas_cov must have shape \(B=2, 6, 6\)"):
        fuse_interval(_resting(2, 5, torch.float64), noise=NOISE, **{**inp, "meas_cov": inp["meas_cov"][:, :3, :3]})
    with pytest.raises(EkfError, match=r"v_ck must have shape \(B=2, 3\)"):
        fuse_interval(_resting(2, 5, torch.float64), noise=NOISE, **{**inp, "v_ck": torch.zeros(3, 3)})
    bad = _resting(2, 5, torch.float64)
    with pytest.raises(EkfError, match=r"interval.gyro/accel must both be \(B, N>=1, 3\)"):
        fuse_interval(ImuInterval(bad.stamps_ns, bad.gyro[..., :2], bad.accel, bad.mask), noise=NOISE, **inp)


def test_indefinite_covariance_raises() -> None:
    inp = _inputs(torch.float64, 1.0)
    inp["meas_cov"] = -inp["meas_cov"]
    with pytest.raises(EkfError, match="not positive definite"):
        fuse_interval(_resting(2, 5, torch.float64), noise=NOISE, **inp)  # type: ignore[arg-type]


def test_config_validation() -> None:
    with pytest.raises(EkfError, match=r"EkfConfig\.var_vel must be a finite variance"):
        EkfConfig(var_vel=-1.0)
    with pytest.raises(EkfError, match="qd_rule must be one of"):
        EkfConfig(qd_rule="trapezoid")
