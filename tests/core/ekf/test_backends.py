"""One EKF, two array back ends: training's torch path and the node's numpy path run the same code
(ekf.fusion._filter_core on ekf.ops.TORCH / ekf.ops.NUMPY) and must agree; NIS gating."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.ekf import EkfConfig, run_filter, run_filter_numpy
from dynadepth_core.ekf.ops import NUMPY, TORCH
from dynadepth_core.imu import ImuInterval, ImuNoise

NOISE = ImuNoise(3e-3, 2e-2, 1e-4, 1e-3)


def _case(seed: int, samples: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    stamps = np.cumsum(np.r_[0, rng.integers(9_000_000, 11_000_000, samples - 1)]).astype(np.int64)
    T_cb = np.eye(4)
    T_cb[:3, :3] = NUMPY.so3_exp(rng.normal(0, 1.0, 3))
    T_cb[:3, 3] = rng.normal(0, 0.3, 3)
    A = rng.normal(size=(18, 18))
    return {
        "stamps_ns": stamps, "gyro": rng.normal(0, 0.2, (samples, 3)),
        "accel": rng.normal(0, 0.5, (samples, 3)) + np.array([0.0, 0.0, 9.81]), "T_cb": T_cb,
        "v_ck": rng.normal(0, 3.0, 3), "g_ck": np.array([0.1, -9.8, 0.2]),
        "P0": 1e-3 * A @ A.T, "bias_gyro": rng.normal(0, 1e-3, 3), "bias_accel": rng.normal(0, 1e-2, 3),
        "meas_phi": rng.normal(0, 0.02, 3), "meas_p": rng.normal(0, 0.5, 3),
        "meas_cov": np.diag(np.r_[np.full(3, 1e-5), np.full(3, 1e-3)]),
    }


def _torch(c: dict[str, np.ndarray], config: EkfConfig, gate: float | None = None, meas: bool = True):
    t = {k: torch.from_numpy(np.asarray(v))[None] for k, v in c.items() if k not in ("stamps_ns", "gyro", "accel")}
    n = c["gyro"].shape[0]
    iv = ImuInterval(torch.from_numpy(c["stamps_ns"])[None], torch.from_numpy(c["gyro"])[None],
                     torch.from_numpy(c["accel"])[None], torch.ones(1, n, dtype=torch.bool))
    m = (t["meas_phi"], t["meas_p"], t["meas_cov"]) if meas else (None, None, None)
    return run_filter(iv, t["T_cb"][0], t["v_ck"], t["g_ck"], NOISE, *m, P0=t["P0"], bias_gyro=t["bias_gyro"],
                      bias_accel=t["bias_accel"], config=config, gate_nis=gate)


def _numpy(c: dict[str, np.ndarray], config: EkfConfig, gate: float | None = None, meas: bool = True):
    kw = dict(c)
    if not meas:
        kw.update(meas_phi=None, meas_p=None, meas_cov=None)
    return run_filter_numpy(noise=NOISE, config=config, gate_nis=gate, **kw)


FIELDS = ("T_ck_ck1", "cov_pose", "T_ck_ck1_prior", "cov_pose_prior", "v_ck1", "g_ck1", "bias_gyro",
          "bias_accel", "P", "P_prior", "P_next", "gain_norm", "innovation", "nis", "dt_s")


@pytest.mark.parametrize("qd_rule", ["midpoint", "paper"])
@pytest.mark.parametrize("samples", [2, 11, 34])
def test_numpy_and_torch_back_ends_agree(qd_rule: str, samples: int) -> None:
    config = EkfConfig(qd_rule=qd_rule)
    for seed in range(3):
        c = _case(seed, samples)
        for meas in (True, False):
            rt, rn = _torch(c, config, meas=meas), _numpy(c, config, meas=meas)
            assert isinstance(rn.P_next, np.ndarray)
            for f in FIELDS:
                a, b = getattr(rt, f).detach().numpy(), getattr(rn, f)
                scale = 1.0 + float(np.abs(np.nan_to_num(a)).max())
                np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12 * scale, err_msg=f, equal_nan=True)


def test_so3_helpers_agree() -> None:
    rng = np.random.default_rng(0)
    phi = np.concatenate([rng.normal(0, 1.0, (20, 3)), rng.normal(0, 1e-4, (5, 3)),
                          rng.normal(0, 1.0, (5, 3)) * 0 + [3.1, 0.05, 0.0]])
    tp = torch.from_numpy(phi)
    np.testing.assert_allclose(NUMPY.so3_exp(phi), TORCH.so3_exp(tp).numpy(), atol=1e-14)
    R = NUMPY.so3_exp(phi)
    np.testing.assert_allclose(NUMPY.so3_log(R), TORCH.so3_log(torch.from_numpy(R)).numpy(), atol=1e-10)
    np.testing.assert_allclose(NUMPY.right_jacobian_inv(phi), TORCH.right_jacobian_inv(tp).numpy(), atol=1e-12)
    np.testing.assert_allclose(NUMPY.skew(phi), TORCH.skew(tp).numpy(), atol=0)


def test_gate_rejects_an_injected_outlier_and_keeps_good_measurements() -> None:
    config = EkfConfig()
    c = _case(1, 11)
    prior = _numpy(c, config, meas=False)
    # a consistent measurement: the prior's own pose -> small NIS, accepted
    good = dict(c, meas_phi=NUMPY.so3_log(prior.T_ck_ck1[0, :3, :3]), meas_p=prior.T_ck_ck1[0, :3, 3])
    r_good = _numpy(good, config, gate=16.8)
    assert bool(r_good.accepted[0]) and r_good.nis[0] < 16.8 and r_good.gain_norm[0] > 0
    # an outlier: 2 m off in translation (>> sqrt(S)): rejected, the result is the IMU prior
    bad = dict(good, meas_p=good["meas_p"] + np.array([2.0, 0.0, 0.0]))
    for run in (_numpy, _torch):
        r = run(bad, config, gate=16.8)
        acc = r.accepted[0] if isinstance(r.accepted, np.ndarray) else r.accepted[0].item()
        assert not acc
        T, Tp = np.asarray(r.T_ck_ck1[0]), np.asarray(r.T_ck_ck1_prior[0])
        np.testing.assert_allclose(T, Tp, atol=1e-12)
        np.testing.assert_allclose(np.asarray(r.P), np.asarray(r.P_prior), atol=0)
        assert float(r.gain_norm[0]) == 0.0
    # without the gate the same outlier drags the estimate
    r_nogate = _numpy(bad, config)
    assert np.linalg.norm(r_nogate.T_ck_ck1[0, :3, 3] - prior.T_ck_ck1[0, :3, 3]) > 0.1
