"""The estimator with a real (randomly initialised) DynaDepth model on a tiny synthetic stream:
finite outputs, SPD covariances, resolution/intrinsics handling, and the bf16 path against fp32."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.estimator import Estimator, EstimatorConfig, EstimatorConfigError, EstimatorResult
from dynadepth_core.estimator.inference import cpu_has_fast_bf16
from dynadepth_core.geometry.undistort import scale_intrinsic_rows
from tests.core.estimator.sim import K_TEST, T_CB, feed_stream, simulate
from tests.core.estimator.test_replay import textured


def run(
    precision: str, n_frames: int = 4, image_hw: tuple[int, int] = (64, 128), **kw: object
) -> list[EstimatorResult]:
    sim = simulate(n_frames=n_frames)
    cfg = EstimatorConfig(**{"checkpoint": "random", "input_size": (64, 128), "precision": precision, "T_cb": T_CB,
                             "vg_init": "nets", **kw})
    est = Estimator(cfg)
    h, w = image_hw
    K = scale_intrinsic_rows(K_TEST, w / 128, h / 64)  # the image's K (pixel centres, as cv2.resize maps them)
    events = sorted([(int(t), 0, i) for i, t in enumerate(sim.imu_ns)] + [(int(t), 1, k) for k, t in
                                                                          enumerate(sim.frame_ns)])
    out: list[EstimatorResult] = []
    for t, kind, i in events:
        if kind == 0:
            est.feed_imu(t, sim.gyro[i], sim.accel[i])
            out += est.poll()
        else:
            out += est.feed_image(t, textured(i, h, w), K)
    return out + est.flush()


def assert_spd(m: np.ndarray) -> None:
    np.testing.assert_allclose(m, m.T, atol=1e-12 * max(1.0, np.abs(m).max()))
    assert np.linalg.eigvalsh(m).min() > 0


@pytest.fixture(scope="module")
def fp32_results() -> list[EstimatorResult]:
    return run("fp32")


def test_random_model_outputs_are_finite_and_spd(fp32_results: list[EstimatorResult]) -> None:
    assert len(fp32_results) == 4
    for r in fp32_results:
        assert r.depth.dtype == np.float32 and r.depth.shape == (64, 128)
        assert np.isfinite(r.depth).all() and (r.depth > 0.05).all()
        for m in (r.T_ck_ck1, r.T_odom_base, r.twist):
            assert np.isfinite(m).all()
        for cov in (r.cov_ck_ck1, r.cov_pose, r.cov_twist):
            assert_spd(cov)
    fused = fp32_results[1:]
    assert all(not r.flags.vision_only for r in fused)
    assert all(0.0 < r.gain_norm <= 1.0 and np.isfinite(r.nis) for r in fused)


def test_depth_resolution_and_intrinsics() -> None:
    big = run("fp32", n_frames=2, image_hw=(128, 256))
    assert big[1].depth.shape == (128, 256)  # default: aligned pixel for pixel with the input
    np.testing.assert_allclose(big[1].K[0, 0], K_TEST[0, 0] * 2)
    small = run("fp32", n_frames=2, image_hw=(128, 256), depth_at_input_resolution=False)
    assert small[1].depth.shape == (64, 128)
    # rescaled back to the network resolution: f/2 and c' = (c + 0.5)/2 - 0.5 (cv2.resize's pixel centres; the
    # corner rule c/2 put the principal point 0.25 px off, a 0.13 % sideways bias in the tracks' translation)
    np.testing.assert_allclose(small[1].K, K_TEST, atol=1e-12)
    assert not np.allclose(big[1].K[:2, 2] / 2, small[1].K[:2, 2])
    # Same network input either way: the downsampled big depth matches the model-resolution one.
    np.testing.assert_allclose(big[1].depth[::2, ::2].mean(), small[1].depth.mean(), rtol=0.02)


@pytest.mark.skipif(not cpu_has_fast_bf16(), reason="bf16 path is only fast (and auto) on AMX/avx512_bf16 CPUs")
def test_bf16_path_close_to_fp32(fp32_results: list[EstimatorResult]) -> None:
    bf16 = run("bf16")
    for a, b in zip(fp32_results, bf16, strict=True):
        rel = np.abs(b.depth - a.depth) / a.depth
        # fp32 output heads (inference.keep_heads_fp32) keep this ~1e-5; without them it is ~1.5e-2.
        assert rel.mean() < 2e-3  # issue #9 bounds the AbsRel change by 0.005 on a trained model
        assert np.isfinite(b.cov_pose).all()
    est = Estimator(EstimatorConfig(checkpoint="random", input_size=(64, 128), precision="auto"))
    assert est.precision == "bf16"


def test_checkpoint_loading_and_input_size_override(tmp_path: Path) -> None:
    from dynadepth_core.nets import build_model, preset_config
    from dynadepth_core.training.checkpoint import save_checkpoint

    path = tmp_path / "m.pt"
    save_checkpoint(path, build_model(preset_config("cpu", height=64, width=128)), half=True)
    est = Estimator(EstimatorConfig(checkpoint=str(path), precision="fp32"))
    assert est.input_size == (64, 128) and est.meta["checkpoint"] == str(path)
    est2 = Estimator(EstimatorConfig(checkpoint=str(path), precision="fp32", input_size=(96, 192)))
    assert est2.input_size == (96, 192)
    assert est2.runner.model.input_size == (96, 192)  # the nets run at the new size: no double resize
    (r,) = est2.feed_image(0, textured(0, 96, 192), K_TEST)
    assert r.depth.shape == (96, 192) and np.isfinite(r.depth).all()
    with pytest.raises(EstimatorConfigError, match="does not exist"):
        Estimator(EstimatorConfig(checkpoint=str(tmp_path / "missing.pt")))


def test_derotating_pose_net_gets_the_gyro_rotation_of_each_interval(tmp_path: Path) -> None:
    """A ``pose_derotate`` checkpoint: the estimator hands the pose net each interval's gyro rotation
    ``R_{c_k-1 c_k}`` (the truth's within the gyro's integration error) and the results stay finite."""
    from dynadepth_core.nets import build_model, preset_config
    from dynadepth_core.training.checkpoint import save_checkpoint

    path = tmp_path / "derot.pt"
    save_checkpoint(path, build_model(preset_config("cpu", height=64, width=128, pose_derotate=True)), half=True)
    sim = simulate(n_frames=5)
    est = Estimator(EstimatorConfig(checkpoint=str(path), precision="fp32", T_cb=T_CB))
    assert est.runner.pose_derotate
    seen: list[np.ndarray] = []
    real_pose = est.runner.pose

    def spy(a, b, with_vg=False, rotation=None):  # type: ignore[no-untyped-def]
        assert rotation is not None
        seen.append(np.asarray(rotation[1]))
        return real_pose(a, b, with_vg, rotation)

    est.runner.pose = spy  # type: ignore[method-assign]
    out = feed_stream(est, sim)
    assert len(out) == 5 and all(np.isfinite(r.T_odom_base).all() for r in out)
    assert len(seen) == 4
    for k, R in enumerate(seen, start=1):
        R_true = sim.T_ck_ck1[k][:3, :3]
        assert np.linalg.norm(R - R_true) < 1e-3, (k, R, R_true)
    assert max(np.linalg.norm(sim.T_ck_ck1[k][:3, :3] - np.eye(3)) for k in range(1, 5)) > 1e-2
