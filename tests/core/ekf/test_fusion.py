"""fuse_interval: IMU-only prior vs preintegration, Jacobians, gradients, padding, degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.ekf import EkfConfig, carry_covariance, fuse_interval
from dynadepth_core.ekf.update import measurement_jacobian, measurement_model
from dynadepth_core.geometry import so3_exp
from dynadepth_core.imu import ImuInterval, ImuNoise, camera_centric_motion, preintegrate_interval, stack_intervals
from tests.core.ekf.ekf_sim import SimBatch, simulate_intervals

NOISE = ImuNoise(gyro_noise=3e-3, accel_noise=2e-2, gyro_bias_rw=1e-4, accel_bias_rw=1e-3)
CONFIG = EkfConfig(var_vel=1e-2, var_grav=1e-4, var_bias_gyro=1e-8, var_bias_accel=1e-3)


@pytest.fixture(scope="module")
def sim() -> SimBatch:
    return simulate_intervals(4, np.random.default_rng(7), NOISE, CONFIG, std_rot=1e-3, std_pos=1e-2)


def _fuse(sim: SimBatch, **kw: object) -> object:
    args = dict(
        interval=sim.interval, T_cb=sim.T_cb, v_ck=sim.v_ck, g_ck=sim.g_ck, meas_phi=sim.meas_phi,
        meas_p=sim.meas_p, meas_cov=sim.meas_cov, noise=NOISE, config=CONFIG,
    )
    args.update(kw)
    return fuse_interval(**args)  # type: ignore[arg-type]


def test_prior_equals_preintegration_and_camera_centric_motion(sim: SimBatch) -> None:
    bg = torch.tensor([[1e-3, -2e-3, 5e-4]]).double().expand(4, 3)
    ba = torch.tensor([[0.05, -0.02, 0.1]]).double().expand(4, 3)
    res = _fuse(sim, bias_gyro=bg, bias_accel=ba)
    pre = preintegrate_interval(sim.interval, bias_gyro=bg, bias_accel=ba)
    expected = camera_centric_motion(pre, sim.T_cb, sim.v_ck, sim.g_ck)
    assert torch.allclose(res.T_ck_ck1_prior, expected, atol=1e-12, rtol=0)  # type: ignore[attr-defined]
    # The fused pose moved away from the prior (the measurement matters), but not far.
    shift = (res.T_ck_ck1 - res.T_ck_ck1_prior).abs().max()  # type: ignore[attr-defined]
    assert 1e-5 < float(shift) < 0.1


def test_prior_covariance_matches_preintegration_covariance(sim: SimBatch) -> None:
    # With a zero initial covariance only IMU noise remains; the EKF's [dphi, dp, dv] block equals the
    # preintegration covariance of [dphi, dalpha, dbeta] rotated into c_k (p = p_cb + R_cb alpha + ...).
    zero = EkfConfig(var_vel=0, var_grav=0, var_bias_gyro=0, var_bias_accel=0)
    res = _fuse(sim, config=zero)
    pre = preintegrate_interval(sim.interval, noise=NOISE)
    R_cb = sim.T_cb[:3, :3]
    rot = torch.block_diag(torch.eye(3, dtype=torch.float64), R_cb, R_cb)
    expected = rot @ pre.cov @ rot.T
    got = res.P_prior[:, :9, :9]  # type: ignore[attr-defined]
    scale = torch.diagonal(expected, dim1=-2, dim2=-1).sqrt()
    norm = scale[:, :, None] * scale[:, None, :]
    # Normalised (correlation-like) comparison: two independent discretisations of the same model.
    assert float(((got - expected) / norm).abs().max()) < 0.01
    # The paper's literal Q_d = Phi G Q G^T Phi^T dt overstates the position variance by ~15% at
    # 10 steps; that is why the midpoint rule is the default (docs/EKF.md).
    paper = _fuse(sim, config=EkfConfig(var_vel=0, var_grav=0, var_bias_gyro=0, var_bias_accel=0, qd_rule="paper"))
    pos_ratio = torch.diagonal(paper.P_prior[:, 3:6, 3:6], dim1=-2, dim2=-1) / torch.diagonal(  # type: ignore[attr-defined]
        expected[:, 3:6, 3:6], dim1=-2, dim2=-1
    )
    assert 1.10 < float(pos_ratio.mean()) < 1.20


def test_measurement_jacobian_matches_finite_differences() -> None:
    torch.manual_seed(0)
    R_ck_bt = so3_exp(torch.randn(2, 3, dtype=torch.float64) * 0.5)
    p_ck_bt = torch.randn(2, 3, dtype=torch.float64)
    R_cb = so3_exp(torch.randn(1, 3, dtype=torch.float64)).expand(2, 3, 3)
    R_bc = R_cb.transpose(-1, -2)
    p_bc = torch.tensor([[0.3, -1.0, 0.7]], dtype=torch.float64).expand(2, 3)
    phi0, p0 = measurement_model(R_ck_bt, p_ck_bt, R_bc, p_bc)
    H = measurement_jacobian(phi0, R_ck_bt, R_cb, p_bc)
    eps = 1e-6
    for j in range(6):
        d = torch.zeros(2, 3, dtype=torch.float64)
        d[:, j % 3] = eps
        if j < 3:
            phi1, p1 = measurement_model(R_ck_bt @ so3_exp(d), p_ck_bt, R_bc, p_bc)
        else:
            phi1, p1 = measurement_model(R_ck_bt, p_ck_bt + d, R_bc, p_bc)
        col = torch.cat((phi1 - phi0, p1 - p0), -1) / eps
        assert torch.allclose(col, H[:, :, j], atol=1e-5), j
    assert float(H[:, :, 6:].abs().max()) == 0.0


def test_carry_covariance_matches_finite_differences() -> None:
    # v' = R_cb (R_hat Exp(dphi))^T (v + dv): the linear map of carry_covariance must match.
    torch.manual_seed(1)
    R_hat = so3_exp(torch.randn(1, 3, dtype=torch.float64) * 0.3)
    R_cb = so3_exp(torch.randn(1, 3, dtype=torch.float64))
    v = torch.randn(1, 3, dtype=torch.float64) * 5
    R_ck1_ck = R_cb @ R_hat.transpose(-1, -2)
    v1 = (R_ck1_ck @ v[..., None])[..., 0]
    A = torch.randn(1, 18, 18, dtype=torch.float64)
    P = A @ A.transpose(-1, -2)
    carried = carry_covariance(P, R_cb, R_ck1_ck, v1, v1)
    J = torch.zeros(3, 18, dtype=torch.float64)
    eps = 1e-6
    for j in list(range(3)) + list(range(6, 9)):
        d = torch.zeros(1, 3, dtype=torch.float64)
        d[:, j % 3] = eps
        if j < 3:
            v1d = (R_cb @ (R_hat @ so3_exp(d)).transpose(-1, -2) @ v[..., None])[..., 0]
        else:
            v1d = (R_ck1_ck @ (v + d)[..., None])[..., 0]
        J[:, j] = ((v1d - v1) / eps)[0]
    expected_vv = J @ P[0] @ J.T
    assert torch.allclose(carried[0, 6:9, 6:9], expected_vv, rtol=1e-5, atol=1e-6)
    assert float(carried[0, :6].abs().max()) == 0.0  # pose error restarts at zero
    assert torch.allclose(carried[0, 12:, 12:], P[0, 12:, 12:])


def test_information_form_identity(sim: SimBatch) -> None:
    # Only the pose is observed, through an invertible block of H: the fused pose covariance is
    # (C_prior^-1 + Gamma^-1)^-1 up to relinearising H at the posterior.
    res = _fuse(sim)
    expected = torch.linalg.inv(torch.linalg.inv(res.cov_pose_prior) + torch.linalg.inv(sim.meas_cov))  # type: ignore[attr-defined]
    rel = (res.cov_pose - expected).abs().max() / expected.abs().max()  # type: ignore[attr-defined]
    assert float(rel) < 1e-3


def test_gradcheck_measurement_covariance_velocity_gravity(sim: SimBatch) -> None:
    b = 2
    iv = ImuInterval(sim.interval.stamps_ns[:b, :5], sim.interval.gyro[:b, :5], sim.interval.accel[:b, :5],
                     sim.interval.mask[:b, :5])
    T_cb = sim.T_cb
    chol0 = torch.linalg.cholesky(sim.meas_cov[:b] + 1e-6 * torch.eye(6, dtype=torch.float64))

    def fn(phi: torch.Tensor, p: torch.Tensor, chol: torch.Tensor, v: torch.Tensor, g: torch.Tensor) -> tuple[
        torch.Tensor, ...
    ]:
        cov = chol @ chol.transpose(-1, -2)
        r = fuse_interval(iv, T_cb, v, g, phi, p, cov, NOISE, config=CONFIG)
        return r.T_ck_ck1[:, :3, :], r.cov_pose * 1e4, r.v_ck1, r.g_ck1, r.nis

    inputs = tuple(
        x.clone().requires_grad_(True)
        for x in (sim.meas_phi[:b], sim.meas_p[:b], chol0, sim.v_ck[:b], sim.g_ck[:b])
    )
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-7, atol=1e-5, rtol=1e-4)


def _pad(iv: ImuInterval, extra: int) -> ImuInterval:
    def rep(x: torch.Tensor) -> torch.Tensor:
        return torch.cat((x, x[:, -1:].expand(x.shape[0], extra, *x.shape[2:])), 1)

    mask = torch.cat((iv.mask, torch.zeros(iv.mask.shape[0], extra, dtype=torch.bool)), 1)
    return ImuInterval(rep(iv.stamps_ns), rep(iv.gyro), rep(iv.accel), mask)


def test_padding_changes_nothing(sim: SimBatch) -> None:
    base = _fuse(sim)
    padded = _fuse(sim, interval=_pad(sim.interval, 6))
    for name in ("T_ck_ck1", "cov_pose", "T_ck_ck1_prior", "P", "P_next", "v_ck1", "g_ck1", "nis"):
        assert torch.allclose(getattr(base, name), getattr(padded, name), atol=1e-13, rtol=1e-12), name
    # Padding garbage (not a repeat of the last sample) is also ignored because its dt is zero.
    junk = _pad(sim.interval, 3)
    junk.gyro[:, -3:] = 5.0
    junk.accel[:, -3:] = -40.0
    junk_res = _fuse(sim, interval=junk)
    assert torch.allclose(base.T_ck_ck1, junk_res.T_ck_ck1, atol=1e-13)  # type: ignore[attr-defined]


def test_batch_of_different_lengths_equals_single_runs(sim: SimBatch) -> None:
    iv = sim.interval
    short = ImuInterval(iv.stamps_ns[:1, :6], iv.gyro[:1, :6], iv.accel[:1, :6], iv.mask[:1, :6])
    full = ImuInterval(iv.stamps_ns[1:2], iv.gyro[1:2], iv.accel[1:2], iv.mask[1:2])
    stacked = stack_intervals([short, full])
    kw = dict(T_cb=sim.T_cb, noise=NOISE, config=CONFIG)
    both = fuse_interval(stacked, v_ck=sim.v_ck[:2], g_ck=sim.g_ck[:2], meas_phi=sim.meas_phi[:2],
                         meas_p=sim.meas_p[:2], meas_cov=sim.meas_cov[:2], **kw)  # type: ignore[arg-type]
    for i, single in enumerate((short, full)):
        one = fuse_interval(single, v_ck=sim.v_ck[i:i + 1], g_ck=sim.g_ck[i:i + 1], meas_phi=sim.meas_phi[i:i + 1],
                            meas_p=sim.meas_p[i:i + 1], meas_cov=sim.meas_cov[i:i + 1], **kw)  # type: ignore[arg-type]
        assert torch.allclose(both.T_ck_ck1[i], one.T_ck_ck1[0], atol=1e-13)
        assert torch.allclose(both.P[i], one.P[0], atol=1e-15, rtol=1e-12)
    assert float(both.dt_s[0]) == pytest.approx(0.05) and float(both.dt_s[1]) == pytest.approx(0.1)


def test_float32_matches_float64(sim: SimBatch) -> None:
    r64 = _fuse(sim)
    r32 = _fuse(sim, interval=sim.interval.to(dtype=torch.float32), T_cb=sim.T_cb.float(), v_ck=sim.v_ck.float(),
                g_ck=sim.g_ck.float(), meas_phi=sim.meas_phi.float(), meas_p=sim.meas_p.float(),
                meas_cov=sim.meas_cov.float())
    assert r32.T_ck_ck1.dtype == torch.float32  # type: ignore[attr-defined]
    assert torch.allclose(r32.T_ck_ck1.double(), r64.T_ck_ck1, atol=2e-5)  # type: ignore[attr-defined]
    rel = (r32.cov_pose.double() - r64.cov_pose).abs().max() / r64.cov_pose.abs().max()  # type: ignore[attr-defined]
    assert float(rel) < 1e-3
