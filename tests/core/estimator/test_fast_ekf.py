"""The numpy hot-path EKF step equals the reference torch filter (ekf.run_filter) to 1e-9."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.ekf import EkfConfig, run_filter
from dynadepth_core.estimator.fast_ekf import fast_fuse
from dynadepth_core.estimator.filter_state import interval_samples
from dynadepth_core.imu import slice_interval
from dynadepth_core.imu.types import ImuNoise
from tests.core.estimator.sim import T_CB


@pytest.mark.parametrize(("seed", "qd_rule"), [(0, "midpoint"), (1, "paper")])
def test_fast_fuse_matches_run_filter(seed: int, qd_rule: str) -> None:
    config = EkfConfig(qd_rule=qd_rule)
    rng = np.random.default_rng(seed)
    m = 40
    stamps = np.cumsum(rng.integers(800_000, 1_200_000, m)).astype(np.int64)  # ~1 kHz, jittered
    gyro = rng.normal(0, 0.3, (m, 3))
    accel = rng.normal(0, 0.5, (m, 3)) + np.array([0.0, 0.0, 9.81])
    t0, t1 = int(stamps[2] + 123_456), int(stamps[-3] - 654_321)
    v, g = rng.normal(0, 2, 3), np.array([0.1, -9.8, 0.2])
    bg, ba = rng.normal(0, 1e-3, 3), rng.normal(0, 1e-2, 3)
    A = rng.normal(0, 1, (18, 18))
    P0 = A @ A.T * 1e-4
    P0[:6, :] = 0.0
    P0[:, :6] = 0.0
    meas_phi, meas_p = rng.normal(0, 0.02, 3), rng.normal(0, 0.3, 3)
    B = rng.normal(0, 1, (6, 6))
    meas_cov = B @ B.T * 1e-6 + np.eye(6) * 1e-7
    noise = ImuNoise(gyro_noise=1e-3, accel_noise=1e-2, gyro_bias_rw=1e-4, accel_bias_rw=1e-3)

    s, gi, ai = interval_samples(stamps, gyro, accel, t0, t1)
    ref_iv = slice_interval(torch.from_numpy(stamps), torch.from_numpy(gyro), torch.from_numpy(accel), t0, t1)
    np.testing.assert_array_equal(s, ref_iv.stamps_ns[0].numpy())
    np.testing.assert_allclose(gi, ref_iv.gyro[0].numpy(), atol=1e-12)

    fast = fast_fuse(s, gi, ai, T_CB, v, g, bg, ba, P0, noise, meas_phi, meas_p, meas_cov, qd_rule=qd_rule)

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.asarray(x, dtype=np.float64))[None]

    ref = run_filter(ref_iv, t(T_CB), t(v), t(g), noise, t(meas_phi), t(meas_p), t(meas_cov), config=config,
                     P0=t(P0), bias_gyro=t(bg), bias_accel=t(ba))
    pairs = {
        "T_ck_ck1": (fast.T_ck_ck1, ref.T_ck_ck1),
        "T_ck_ck1_prior": (fast.T_ck_ck1_prior, ref.T_ck_ck1_prior),
        "cov_pose": (fast.cov_pose, ref.cov_pose),
        "v_ck1": (fast.v_ck1, ref.v_ck1),
        "g_ck1": (fast.g_ck1, ref.g_ck1),
        "bias_accel": (fast.bias_accel, ref.bias_accel),
        "P_next": (fast.P_next, ref.P_next),
    }
    for name, (a, b) in pairs.items():
        b_np = b[0].numpy()
        np.testing.assert_allclose(a, b_np, rtol=1e-7, atol=1e-9 * max(1.0, np.abs(b_np).max()), err_msg=name)
    assert fast.gain_norm == pytest.approx(float(ref.gain_norm[0]), rel=1e-7)
    assert fast.nis == pytest.approx(float(ref.nis[0]), rel=1e-6)
    assert 0.01 < fast.gain_norm < 1.0  # the measurement does move the state
