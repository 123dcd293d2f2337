"""Preintegration against closed-form motion (issue #3 items 1, 4, 5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.geometry.so3 import so3_log
from dynadepth_core.imu import (
    ImuError,
    ImuNoise,
    preintegrate,
    preintegrate_interval,
    slice_interval,
    stack_intervals,
)
from dynadepth_core.imu.simulate import exact_preintegration
from tests.core.imu.conftest import simulate
from tests.core.imu.recursive_reference import recursive_cov_and_jacobians

T0, T1 = 200_000_000, 300_000_000  # a 0.1 s frame interval, not aligned to every rate's samples


def _errors(pre, exact) -> tuple[float, float, float]:  # type: ignore[no-untyped-def]
    rot = so3_log(pre.delta_R.transpose(-1, -2) @ torch.as_tensor(exact.delta_R)).norm().item()
    return (
        rot,
        float(np.linalg.norm(pre.alpha.numpy() - exact.alpha)),
        float(np.linalg.norm(pre.beta.numpy() - exact.beta)),
    )


def test_constant_rate_is_exact(constant_rate) -> None:  # type: ignore[no-untyped-def]
    # Constant gyro and world acceleration: midpoint integrates rotation exactly and the rest to
    # within the tiny rotation-induced curvature of R a.
    imu = simulate(constant_rate, 200.0)
    t0, t1 = T0 + 1_234_567, T1 + 1_234_567
    pre = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, t0, t1)
    exact = exact_preintegration(constant_rate, t0 * 1e-9, t1 * 1e-9)
    rot, pos, vel = _errors(pre, exact)
    assert rot < 1e-12
    assert pos < 1e-9
    assert vel < 1e-8
    assert pre.dt.item() == pytest.approx(0.1, abs=1e-15)


def test_midpoint_meets_issue_tolerances_at_100hz(sinusoid) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 100.0)
    pre = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, T1, scheme="midpoint")
    rot, pos, vel = _errors(pre, exact_preintegration(sinusoid, T0 * 1e-9, T1 * 1e-9))
    assert rot < 3e-6
    assert pos < 2e-5
    assert vel < 5e-6
    # Pitfall #1: the position delta is the double integral (~ v dt + a dt^2 / 2 with a ~ g here),
    # not a sum of a dt^2 (which would be ~10x smaller over 10 samples).
    assert np.linalg.norm(pre.alpha.numpy()) == pytest.approx(0.5 * 9.80665 * 0.01, rel=0.05)


@pytest.mark.parametrize("scheme,min_order", [("midpoint", 1.9), ("euler", 0.9)])
def test_error_shrinks_with_rate(sinusoid, scheme: str, min_order: float) -> None:  # type: ignore[no-untyped-def]
    exact = exact_preintegration(sinusoid, T0 * 1e-9, T1 * 1e-9)
    errs = []
    for rate in (100.0, 200.0, 400.0):
        imu = simulate(sinusoid, rate)
        errs.append(_errors(preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, T1, scheme=scheme), exact))
    errs_arr = np.array(errs)  # (rates, [rot, pos, vel])
    orders = np.log2(errs_arr[:-1] / errs_arr[1:])
    assert (orders > min_order).all(), orders
    assert (errs_arr[:, 1] < (5e-5 if scheme == "euler" else 2e-5)).all()


def test_batched_equals_single_and_float32(sinusoid) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 200.0)
    t0 = np.array([100_000_000, 205_000_000, 500_000_000])
    t1 = t0 + np.array([100_000_000, 50_000_000, 3_000_000])
    bg = torch.tensor([[0.01, 0.0, -0.02], [0.0, 0.03, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    batch = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, t0, t1, bias_gyro=bg)
    assert batch.delta_R.shape == (3, 3, 3) and batch.cov.shape == (3, 9, 9) and batch.dt.shape == (3,)
    for k in range(3):
        one = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, int(t0[k]), int(t1[k]), bias_gyro=bg[k])
        assert torch.allclose(one.alpha, batch.alpha[k], atol=1e-14)
        assert torch.allclose(one.cov, batch.cov[k], rtol=1e-10, atol=1e-20)
        assert torch.allclose(one.dbeta_dbg, batch.dbeta_dbg[k], atol=1e-14)
    f32 = preintegrate(
        imu.stamps_ns, torch.tensor(imu.gyro, dtype=torch.float32), torch.tensor(imu.accel, dtype=torch.float32), t0, t1
    )
    assert f32.alpha.dtype == torch.float32 and f32.cov.dtype == torch.float32
    ref = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, t0, t1)
    assert torch.allclose(f32.alpha.double(), ref.alpha, atol=1e-6)
    assert torch.allclose(f32.delta_R.double(), ref.delta_R, atol=1e-6)


def test_bias_correction_matches_reintegration(sinusoid) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 200.0)
    pre = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, T1)
    bg = torch.tensor([2e-3, -1e-3, 3e-3], dtype=torch.float64)
    ba = torch.tensor([0.05, -0.02, 0.04], dtype=torch.float64)
    again = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, T1, bias_gyro=bg, bias_accel=ba)
    fixed = pre.corrected(bg, ba)
    # First order: the residual is O(|db|^2) ~ 1e-8, far below the bias effect itself (~1e-3).
    assert (again.alpha - fixed.alpha).norm() < 2e-8 < 1e-4 < (again.alpha - pre.alpha).norm()
    assert (again.beta - fixed.beta).norm() < 1e-6 < 1e-3 < (again.beta - pre.beta).norm()
    assert so3_log(again.delta_R.transpose(-1, -2) @ fixed.delta_R).norm() < 1e-9


def test_covariance_matches_monte_carlo(sinusoid, rng) -> None:  # type: ignore[no-untyped-def]
    # 3000 noisy realisations of one interval; the sample covariance of the errors of
    # [Log(dR_true^T dR), alpha, beta] must match the propagated 9x9 covariance (both schemes).
    noise = ImuNoise(gyro_noise=2e-3, accel_noise=2e-2, gyro_bias_rw=0.0, accel_bias_rw=0.0)
    imu = simulate(sinusoid, 100.0)
    clean = slice_interval(imu.stamps_ns, imu.gyro, imu.accel, 200_000_000, 300_000_000)
    runs = 3000
    n = clean.gyro.shape[1]
    std = torch.tensor(1 / np.sqrt(0.01))
    for scheme in ("midpoint", "euler"):
        white_g = torch.as_tensor(rng.standard_normal((runs, n, 3)))
        white_a = torch.as_tensor(rng.standard_normal((runs, n, 3)))
        g = clean.gyro.expand(runs, n, 3) + noise.gyro_noise * std * white_g
        a = clean.accel.expand(runs, n, 3) + noise.accel_noise * std * white_a
        noisy = type(clean)(clean.stamps_ns.expand(runs, n), g, a, clean.mask.expand(runs, n))
        ref = preintegrate_interval(clean, noise=noise, scheme=scheme)
        out = preintegrate_interval(noisy, scheme=scheme)
        err = torch.cat(
            (so3_log(ref.delta_R.transpose(-1, -2) @ out.delta_R), out.alpha - ref.alpha, out.beta - ref.beta), -1
        )
        sample_cov = torch.cov(err.T)
        predicted = ref.cov[0]
        diag_ratio = torch.diagonal(sample_cov) / torch.diagonal(predicted)
        # The per-step model is exact for euler; midpoint shares each sample between two steps,
        # which the per-step model does not correlate (measured ~5% low). Estimator noise ~2.6%.
        tol = 0.12 if scheme == "euler" else 0.15
        assert ((diag_ratio - 1).abs() < tol).all(), (scheme, diag_ratio)


def test_gradcheck_wrt_biases(sinusoid) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 100.0, t_end_s=0.2)
    iv = stack_intervals(
        [slice_interval(imu.stamps_ns, imu.gyro, imu.accel, 10_000_000, 65_000_000),
         slice_interval(imu.stamps_ns, imu.gyro, imu.accel, 100_000_000, 131_000_000)]
    )
    bg = torch.tensor([[0.01, -0.02, 0.03], [0.0, 0.01, -0.01]], dtype=torch.float64, requires_grad=True)
    ba = torch.tensor([[0.1, -0.2, 0.05], [0.0, 0.3, 0.1]], dtype=torch.float64, requires_grad=True)
    for scheme in ("midpoint", "euler"):

        def fn(bg_: torch.Tensor, ba_: torch.Tensor, scheme: str = scheme) -> tuple[torch.Tensor, ...]:
            pre = preintegrate_interval(iv, bg_, ba_, ImuNoise(), scheme)
            return pre.delta_R, pre.alpha, pre.beta, pre.cov * 1e6, pre.dbeta_dbg

        # fast_mode checks random projections of the Jacobian (full mode is ~100x slower here).
        assert torch.autograd.gradcheck(fn, (bg, ba), eps=1e-6, atol=1e-7, fast_mode=True)


def test_bias_jacobians_match_autograd(sinusoid) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 100.0)
    iv = slice_interval(imu.stamps_ns, imu.gyro, imu.accel, T0, T1)
    for scheme in ("midpoint", "euler"):
        pre = preintegrate_interval(iv, scheme=scheme)
        zero = torch.zeros(3, dtype=torch.float64)
        ja = torch.autograd.functional.jacobian(
            lambda ba, scheme=scheme: preintegrate_interval(iv, None, ba, scheme=scheme).alpha[0], zero
        )
        jb = torch.autograd.functional.jacobian(
            lambda bg, scheme=scheme: preintegrate_interval(iv, bg, None, scheme=scheme).beta[0], zero
        )
        assert torch.allclose(pre.dalpha_dba[0], ja, atol=1e-12)
        assert torch.allclose(pre.dbeta_dbg[0], jb, rtol=1e-6, atol=1e-12)


def test_duplicates_padding_and_one_sample(sinusoid) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 100.0)
    ref = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, T1)
    # Duplicate every 3rd sample (same stamp, same values): dt = 0 steps add nothing, no NaN.
    idx = np.sort(np.concatenate((np.arange(imu.stamps_ns.size), np.arange(0, imu.stamps_ns.size, 3))))
    dup = preintegrate(imu.stamps_ns[idx], imu.gyro[idx], imu.accel[idx], T0, T1)
    assert torch.isfinite(dup.cov).all()
    assert torch.allclose(dup.alpha, ref.alpha, atol=1e-15) and torch.allclose(dup.cov, ref.cov, rtol=1e-12)
    # Padding (mask False) integrates to nothing.
    padded = preintegrate_interval(slice_interval(imu.stamps_ns, imu.gyro, imu.accel, T0, T1, pad_to=30))
    assert torch.allclose(padded.beta[0], ref.beta, atol=1e-15) and padded.dt.item() == pytest.approx(0.1)
    # A 15 ms interval with a single stream sample inside it: 3 samples (t0, sample, t1).
    short = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, 205_000_000, 220_000_000)
    rot, pos, vel = _errors(short, exact_preintegration(sinusoid, 0.205, 0.220))
    assert rot < 3e-7 and pos < 3e-7 and vel < 3e-6
    # No sample inside, and a zero-length interval.
    none_inside = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, 201_000_000, 209_000_000)
    assert torch.isfinite(none_inside.cov).all() and none_inside.dt.item() == pytest.approx(0.008)
    empty = preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, T0)
    assert torch.equal(empty.delta_R, torch.eye(3, dtype=torch.float64)) and empty.alpha.abs().max() == 0


def test_bad_inputs_raise_clear_errors(sinusoid) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 100.0)
    stamps = imu.stamps_ns.copy()
    stamps[[20, 21]] = stamps[[21, 20]]
    with pytest.raises(ImuError, match="not sorted: sample 21"):
        preintegrate(stamps, imu.gyro, imu.accel, T0, T1)
    gyro = imu.gyro.copy()
    gyro[25, 1] = np.nan
    with pytest.raises(ImuError, match=r"sample 25 .* NaN"):
        preintegrate(imu.stamps_ns, gyro, imu.accel, T0, T1)
    with pytest.raises(ImuError, match="do not cover the interval"):
        preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, 2_000_000_000)
    with pytest.raises(ImuError, match="unknown preintegration scheme 'rk4'"):
        preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, T1, scheme="rk4")
    with pytest.raises(ImuError, match="integer nanoseconds"):
        preintegrate(imu.stamps_ns * 1e-9, imu.gyro, imu.accel, T0, T1)
    with pytest.raises(ImuError, match="does not broadcast"):
        preintegrate(imu.stamps_ns, imu.gyro, imu.accel, T0, T1, bias_gyro=torch.zeros(2, 3))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu(sinusoid) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 200.0)
    iv = slice_interval(imu.stamps_ns, imu.gyro, imu.accel, T0, T1)
    cpu = preintegrate_interval(iv, torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64))
    for dtype in (torch.float64, torch.float32):
        gpu = preintegrate_interval(iv.to("cuda", dtype), torch.tensor([0.01, 0.0, 0.0], device="cuda"))
        assert gpu.alpha.device.type == "cuda" and gpu.alpha.dtype == dtype
        tol = 1e-12 if dtype == torch.float64 else 1e-5
        assert torch.allclose(gpu.alpha.cpu().double(), cpu.alpha, atol=tol)
        assert torch.allclose(gpu.cov.cpu().double(), cpu.cov, rtol=1e-3 if dtype == torch.float32 else 1e-9)


@pytest.mark.parametrize("scheme", ["midpoint", "euler"])
def test_closed_form_equals_step_recursion(sinusoid, scheme: str) -> None:  # type: ignore[no-untyped-def]
    imu = simulate(sinusoid, 200.0)
    iv = stack_intervals(
        [slice_interval(imu.stamps_ns, imu.gyro, imu.accel, T0, T1),
         slice_interval(imu.stamps_ns, imu.gyro, imu.accel, 401_000_000, 433_000_000, pad_to=21)]
    )
    noise = ImuNoise(gyro_noise=1e-3, accel_noise=1e-2)
    pre = preintegrate_interval(iv, noise=noise, scheme=scheme)
    cov_ref, jac_ref = recursive_cov_and_jacobians(iv, noise, scheme)
    assert torch.allclose(pre.cov, cov_ref, rtol=1e-9, atol=1e-20)
    jac = torch.cat(
        (
            torch.cat((pre.dR_dbg, torch.zeros_like(pre.dR_dbg)), -1),
            torch.cat((pre.dalpha_dbg, pre.dalpha_dba), -1),
            torch.cat((pre.dbeta_dbg, pre.dbeta_dba), -1),
        ),
        -2,
    )
    assert torch.allclose(jac, jac_ref, rtol=1e-9, atol=1e-15)
