"""Velocity aiding of the runtime filter (GNSS speed, vertical speed, no-side-slip): models, gating, benefit.

The filter is camera-centric and has no heading, so GNSS enters as its speed |v| (and its up
component along the filter's gravity); these tests check the Jacobians by finite differences, that
both back ends agree, that a speed update pulls a wrong velocity to the truth on a simulated drive
(and keeps the covariance consistent there), and that the chi^2 gate rejects an outlier speed.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.ekf import EkfConfig, VelocityAiding, run_filter, run_filter_numpy
from dynadepth_core.ekf.errors import EkfError
from dynadepth_core.ekf.ops import NUMPY
from dynadepth_core.ekf.update import nonholonomic_model, speed_model, vertical_speed_model
from dynadepth_core.geometry.so3_np import so3_exp
from dynadepth_core.imu import ImuNoise
from tests.core.ekf.ekf_sim import SimDrive, simulate_drive

NOISE = ImuNoise(gyro_noise=3e-3, accel_noise=2e-2, gyro_bias_rw=1e-4, accel_bias_rw=1e-3)
CONFIG = EkfConfig(var_vel=1e-2, var_grav=1e-4, var_bias_gyro=1e-8, var_bias_accel=1e-3)


def _numeric_H(h, x0: np.ndarray, eps: float = 1e-6) -> np.ndarray:  # type: ignore[no-untyped-def]
    cols = []
    for i in range(x0.shape[0]):
        d = np.zeros_like(x0)
        d[i] = eps
        cols.append((h(x0 + d) - h(x0 - d)) / (2 * eps))
    return np.stack(cols, -1)


def test_models_match_finite_differences() -> None:
    rng = np.random.default_rng(3)
    R = so3_exp(rng.normal(size=3) * 0.3)
    v, dv, g = np.array([8.0, -0.4, 0.7]), np.array([0.05, 0.01, -0.02]), np.array([0.1, -9.7, 1.2])
    tau = np.array([0.063])
    R_base_b = so3_exp(np.array([0.02, -0.03, 0.5]))
    h_s, H_s = speed_model(v[None], dv[None], tau, NUMPY)
    # error state [dphi, dp, dv, dg, ...]: perturb v and g (and phi for the non-holonomic model)
    num_v = _numeric_H(lambda x: np.linalg.norm(x - dv - 0 * tau[0]), v)
    np.testing.assert_allclose(H_s[0, 0, 6:9], num_v, atol=1e-6)
    np.testing.assert_allclose(H_s[0, 0, 9:12], tau[0] * num_v, atol=1e-9)  # v(t_m) = v_end - dv + tau dg
    assert h_s[0, 0] == pytest.approx(np.linalg.norm(v - dv))
    _h_u, H_u = vertical_speed_model(v[None], dv[None], tau, g[None], NUMPY)
    np.testing.assert_allclose(H_u[0, 0, 6:9], _numeric_H(lambda x: (x - dv) @ g / np.linalg.norm(g), v), atol=1e-6)
    h_n, H_n = nonholonomic_model(R[None], v[None], R_base_b[None], NUMPY)
    num_phi = _numeric_H(lambda e: (R_base_b @ (R @ so3_exp(e)).T @ v)[1:3], np.zeros(3))
    num_vn = _numeric_H(lambda x: (R_base_b @ R.T @ x)[1:3], v)
    np.testing.assert_allclose(H_n[0, :, 0:3], num_phi, atol=1e-5)
    np.testing.assert_allclose(H_n[0, :, 6:9], num_vn, atol=1e-6)
    np.testing.assert_allclose(h_n[0], (R_base_b @ R.T @ v)[1:3])


@pytest.fixture(scope="module")
def drive() -> SimDrive:
    # pose measurements 5 cm / 1 mrad: the velocity is poorly held by vision alone
    return simulate_drive(20.0, np.random.default_rng(1), NOISE, CONFIG, std_rot=1e-3, std_pos=5e-2)


def _run(drive: SimDrive, speed_std: float | None, v0_error: np.ndarray, rng: np.random.Generator,
         gate: float | None = None, outlier_at: int | None = None) -> dict[str, np.ndarray]:
    """The recursive numpy filter over the drive, optionally with a speed at each frame's end."""
    T_cb = drive.T_cb.numpy()
    v = drive.v_ck0[0].numpy() + v0_error
    g, bg, ba = drive.g_ck0[0].numpy(), np.zeros(3), np.zeros(3)
    P = np.diag(np.repeat([0.0, 0.0, 0.25, 1e-4, 1e-8, 1e-3], 3))
    errs, nees_v, accepted = [], [], []
    for k, iv in enumerate(drive.intervals):
        aid = None
        if speed_std is not None:
            true_speed = float(np.linalg.norm(drive.true_v_ck1[k]))
            z = true_speed + rng.normal() * speed_std + (5.0 if k == outlier_at else 0.0)
            n = iv.stamps_ns.shape[1]
            aid = VelocityAiding(speed=z, speed_var=speed_std**2, speed_index=n - 1, speed_tau_s=0.0, speed_gate=gate)
        res = run_filter_numpy(iv.stamps_ns[0].numpy(), iv.gyro[0].numpy(), iv.accel[0].numpy(), T_cb, v, g, NOISE,
                               drive.meas_phi[k].numpy(), drive.meas_p[k].numpy(), drive.meas_cov[k].numpy(),
                               P0=P, bias_gyro=bg, bias_accel=ba, config=CONFIG, aiding=aid)
        v, g, bg, ba, P = res.v_ck1[0], res.g_ck1[0], res.bias_gyro[0], res.bias_accel[0], res.P_next[0]
        e = v - drive.true_v_ck1[k]
        errs.append(e)
        nees_v.append(float(e @ np.linalg.solve(P[6:9, 6:9], e)))
        if aid is not None:
            accepted.append(bool(res.speed_accepted[0]))
    return {"err": np.array(errs), "nees_v": np.array(nees_v), "accepted": np.array(accepted)}


def test_speed_update_pulls_a_wrong_velocity_to_the_truth(drive: SimDrive) -> None:
    v0_error = 0.1 * drive.v_ck0[0].numpy()  # a 10 % scale error (as the alignment inherits from the pose net)
    without = _run(drive, None, v0_error, np.random.default_rng(5))
    with_gnss = _run(drive, 0.05, v0_error, np.random.default_rng(5))
    u = drive.true_v_ck1 / np.linalg.norm(drive.true_v_ck1, axis=1, keepdims=True)
    # the speed fixes the along-track velocity (lateral/vertical stay with vision and the IMU)
    rms = {name: float(np.sqrt(((r["err"] * u).sum(1)[20:] ** 2).mean())) for name, r in
           (("without", without), ("with", with_gnss))}
    assert rms["with"] < 0.5 * rms["without"], rms  # measured 0.026 vs 0.084 m/s
    first = float(np.linalg.norm(with_gnss["err"][0]))
    assert first < 0.5 * float(np.linalg.norm(v0_error))  # the very first speed update removes most of it
    # consistency of the aided velocity: mean NEES (3 dof) over 180 correlated frames, a loose band
    assert 1.0 < float(with_gnss["nees_v"][20:].mean()) < 6.0
    assert with_gnss["accepted"].all()


def test_speed_gate_rejects_an_injected_outlier(drive: SimDrive) -> None:
    gated = _run(drive, 0.05, np.zeros(3), np.random.default_rng(7), gate=10.83, outlier_at=60)
    assert not gated["accepted"][60] and gated["accepted"].sum() == len(gated["accepted"]) - 1
    taken = _run(drive, 0.05, np.zeros(3), np.random.default_rng(7), gate=None, outlier_at=60)
    assert np.linalg.norm(taken["err"][60]) > 1.0  # ungated, the 5 m/s outlier drags the velocity
    assert np.linalg.norm(gated["err"][60]) < 0.3


def test_backends_agree_with_aiding(drive: SimDrive) -> None:
    iv = drive.intervals[10]
    n = iv.stamps_ns.shape[1]
    T_cb, v, g = drive.T_cb.numpy(), drive.v_ck0[0].numpy(), drive.g_ck0[0].numpy()
    P = np.diag(np.repeat([0.0, 0.0, 0.04, 1e-4, 1e-8, 1e-3], 3))
    R_base_b = np.eye(3)
    args = (drive.meas_phi[10].numpy(), drive.meas_p[10].numpy(), drive.meas_cov[10].numpy())
    aid_np = VelocityAiding(speed=10.2, speed_var=0.01, speed_index=n // 2, speed_tau_s=0.05, speed_gate=None,
                            vertical_speed=0.1, vertical_var=0.02, R_base_b=R_base_b, nonholonomic_var=0.04)
    res_np = run_filter_numpy(iv.stamps_ns[0].numpy(), iv.gyro[0].numpy(), iv.accel[0].numpy(), T_cb, v, g, NOISE,
                              *args, P0=P, config=CONFIG, aiding=aid_np)

    def t(x: np.ndarray | float) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, dtype=np.float64))[None]

    aid_t = VelocityAiding(speed=t(10.2), speed_var=t(0.01), speed_index=torch.tensor([n // 2]),
                           speed_tau_s=t(0.05), vertical_speed=t(0.1), vertical_var=t(0.02),
                           R_base_b=t(R_base_b), nonholonomic_var=0.04)
    res_t = run_filter(iv, drive.T_cb, t(v), t(g), NOISE, *(torch.from_numpy(a)[None] for a in args), P0=t(P),
                       config=CONFIG, aiding=aid_t)
    for name in ("T_ck_ck1", "cov_pose", "v_ck1", "P_next", "speed_nis"):
        np.testing.assert_allclose(getattr(res_t, name).numpy(), getattr(res_np, name), rtol=1e-9, atol=1e-12,
                                   err_msg=name)
    plain = run_filter_numpy(iv.stamps_ns[0].numpy(), iv.gyro[0].numpy(), iv.accel[0].numpy(), T_cb, v, g, NOISE,
                             *args, P0=P, config=CONFIG)
    assert not np.allclose(plain.v_ck1, res_np.v_ck1)  # the aiding did something


def test_constraint_vertical_variance_of_its_own(drive: SimDrive) -> None:
    """The constraint's vertical axis takes its own variance (both back ends alike); equal variances are the old
    single one."""
    iv = drive.intervals[10]
    T_cb, v, g = drive.T_cb.numpy(), drive.v_ck0[0].numpy(), drive.g_ck0[0].numpy()
    v = v + np.array([0.0, 0.3, 0.0])  # a vertical (camera y) velocity error for the constraint to act on
    P = np.diag(np.repeat([0.0, 0.0, 0.04, 1e-4, 1e-8, 1e-3], 3))
    R_base_b = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]) @ T_cb[:3, :3]  # base <- camera <- b
    args = (drive.meas_phi[10].numpy(), drive.meas_p[10].numpy(), drive.meas_cov[10].numpy())

    def run(vvar: float | None, var: float = 0.04) -> object:
        aid = VelocityAiding(R_base_b=R_base_b, nonholonomic_var=var, nonholonomic_vertical_var=vvar)
        return run_filter_numpy(iv.stamps_ns[0].numpy(), iv.gyro[0].numpy(), iv.accel[0].numpy(), T_cb, v, g, NOISE,
                                *args, P0=P, config=CONFIG, aiding=aid)

    one, same, tight = run(None), run(0.04), run(1e-4)
    np.testing.assert_array_equal(one.P_next, same.P_next)
    base_v = lambda res: (R_base_b @ T_cb[:3, :3].T @ res.v_ck1[0])  # noqa: E731 (base_link velocity)
    assert abs(base_v(tight)[2]) < 0.5 * abs(base_v(one)[2])  # a tighter vertical variance pulls harder
    assert abs(base_v(tight)[1] - base_v(one)[1]) < 0.2 * abs(base_v(one)[1]) + 1e-3  # sideways nearly unchanged

    def t(x: np.ndarray | float) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, dtype=np.float64))[None]

    res_t = run_filter(iv, drive.T_cb, t(v), t(g), NOISE, *(torch.from_numpy(a)[None] for a in args), P0=t(P),
                       config=CONFIG, aiding=VelocityAiding(R_base_b=t(R_base_b), nonholonomic_var=0.04,
                                                            nonholonomic_vertical_var=1e-4))
    for name in ("v_ck1", "P_next", "T_ck_ck1", "cov_pose"):
        np.testing.assert_allclose(getattr(res_t, name).numpy(), getattr(tight, name), rtol=1e-9, atol=1e-12,
                                   err_msg=name)
    with pytest.raises(EkfError, match="nonholonomic_vertical_var"):
        run(-1.0)
