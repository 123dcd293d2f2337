"""``Estimator.prepare``: the networks run while a frame waits for its IMU coverage, and the results are
those of ``poll`` alone (the node calls it when nothing is ready; docs/PERFORMANCE.md)."""

from __future__ import annotations

import numpy as np

from dynadepth_core.estimator import Estimator, EstimatorConfig, EstimatorResult
from tests.core.estimator.sim import K_TEST, T_CB, StubModel, index_image, simulate


def _stream(est: Estimator, sim, image, prepare: bool, reset_at: int | None = None,  # type: ignore[no-untyped-def]
            frames: list[int] | None = None, imu_gap: tuple[int, int] | None = None) -> list[EstimatorResult]:
    """Feed IMU and images in stamp order; after each image (which waits for the next IMU sample) call
    ``prepare`` when asked; optionally reset the filter right after a prepared frame, feed only ``frames``
    and leave out the IMU samples strictly between the stamps ``imu_gap``."""
    # an image before the IMU sample of its own stamp: it arrives first and waits (as live, the node's case)
    frames = list(range(len(sim.frame_ns))) if frames is None else frames
    gap = imu_gap or (0, 0)
    events = sorted([(int(sim.frame_ns[k]), 0, k) for k in frames]
                    + [(int(t), 1, i) for i, t in enumerate(sim.imu_ns) if not gap[0] < t < gap[1]])
    out: list[EstimatorResult] = []
    for stamp, kind, i in events:
        if kind == 1:
            est.feed_imu(stamp, sim.gyro[i], sim.accel[i])
            out += est.poll()
            continue
        ready = est.feed_image(stamp, image(i), K_TEST)
        out += ready
        if prepare and not ready:
            assert est.prepare()  # the frame waits for the next IMU sample: its networks run now
            assert not est.prepare()  # once per frame
        if reset_at == i:
            est.reset("test")
    return out + est.flush()


def _assert_same(a: list[EstimatorResult], b: list[EstimatorResult]) -> None:
    assert [r.stamp_ns for r in a] == [r.stamp_ns for r in b] and len(a) > 3
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra.depth, rb.depth)
        np.testing.assert_allclose(ra.T_ck_ck1, rb.T_ck_ck1, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ra.cov_ck_ck1, rb.cov_ck_ck1, rtol=1e-12, atol=0)
        np.testing.assert_allclose(ra.T_odom_base, rb.T_odom_base, rtol=0, atol=1e-12)
        assert ra.flags == rb.flags


def test_prepared_frames_give_the_results_of_poll_alone() -> None:
    sim = simulate(n_frames=8)

    def run(prepare: bool) -> tuple[list[EstimatorResult], Estimator]:
        est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", vg_init="nets"), model=StubModel(sim))
        return _stream(est, sim, index_image, prepare), est

    plain, _ = run(False)
    ahead, est = run(True)
    _assert_same(plain, ahead)
    assert est.stats.frames_nets_ahead == 7
    assert all("nets_ahead" in r.timing_s for r in ahead[1:]) and "nets_ahead" not in plain[1].timing_s


def test_a_reset_after_prepare_drops_the_prepared_frame_with_the_others() -> None:
    sim = simulate(n_frames=8)

    def run(prepare: bool) -> list[EstimatorResult]:
        est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", vg_init="nets"), model=StubModel(sim))
        out = _stream(est, sim, index_image, prepare, reset_at=4)
        assert est._ahead is None or est._ahead.frame.stamp_ns != int(sim.frame_ns[4])
        return out

    plain, ahead = run(False), run(True)
    _assert_same(plain, ahead)
    assert sum(r.flags.reset for r in ahead) == 1 and int(sim.frame_ns[4]) not in [r.stamp_ns for r in ahead]


def test_a_reset_inside_poll_discards_the_prepared_pair_but_keeps_the_depth() -> None:
    """Frame 4 missing and no IMU between frames 3 and 5: frame 5 was prepared against frame 3, then its
    processing resets the filter (a long gap the IMU does not bridge) and it becomes a first frame. The
    pose net's pair (3, 5) ran ahead for nothing; the published results equal the plain run's."""
    sim = simulate(n_frames=8)
    t3, t5 = int(sim.frame_ns[3]), int(sim.frame_ns[5])

    def run(prepare: bool) -> tuple[list[EstimatorResult], StubModel]:
        model = StubModel(sim)
        est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", vg_init="nets", long_gap_s=0.15), model=model)
        return _stream(est, sim, index_image, prepare, frames=[0, 1, 2, 3, 5, 6, 7], imu_gap=(t3, t5)), model

    (plain, _), (ahead, model) = run(False), run(True)
    _assert_same(plain, ahead)
    (after_gap,) = [r for r in ahead if r.stamp_ns == t5]
    assert after_gap.flags.reset and after_gap.flags.first_frame
    assert (3, 5) in model.pose_calls  # the prepared pair, discarded by the reset


def test_prepare_with_a_real_network_and_tracks() -> None:
    """An untrained network of the CPU preset on a textured scene sliding sideways: depth, tracks and
    pose net run ahead; everything published is bit-identical to the plain run."""
    sim = simulate(n_frames=6)
    texture = (np.random.default_rng(3).random((64, 200, 3)) * 255).astype(np.uint8)

    def image(k: int) -> np.ndarray:
        return np.ascontiguousarray(texture[:, 4 * k: 4 * k + 128])

    def run(prepare: bool) -> tuple[list[EstimatorResult], Estimator]:
        cfg = EstimatorConfig(T_cb=T_CB, checkpoint="random", random_preset="cpu", input_size=(64, 128),
                              precision="fp32", backend="eager", visual_translation="tracks", seed=1)
        est = Estimator(cfg)
        return _stream(est, sim, image, prepare), est

    plain, _ = run(False)
    ahead, est = run(True)
    _assert_same(plain, ahead)
    assert est.stats.frames_nets_ahead == 5 and est.stats.tracks_used + est.stats.tracks_fallbacks == 5


def test_prepare_does_nothing_when_the_frame_is_ready_or_absent() -> None:
    sim = simulate(n_frames=3)
    est = Estimator(EstimatorConfig(T_cb=T_CB, precision="fp32", vg_init="nets"), model=StubModel(sim))
    assert not est.prepare()  # nothing pending
    for i, t in enumerate(sim.imu_ns):
        if t <= sim.frame_ns[1] + 10_000_000:
            est.feed_imu(int(t), sim.gyro[i], sim.accel[i])
    est.submit_image(int(sim.frame_ns[0]), index_image(0), K_TEST)
    est.submit_image(int(sim.frame_ns[1]), index_image(1), K_TEST)
    assert not est.prepare()  # the oldest frame is ready: poll runs it
    assert len(est.poll()) == 2 and est.stats.frames_nets_ahead == 0


def test_a_derotating_pose_net_runs_in_poll_with_the_gyro_rotation(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``pose_derotate``: prepare runs the depth net only; the pose net runs once per pair, in poll, with
    the interval's gyro rotation; the results equal the plain run's."""
    from dynadepth_core.nets import build_model, preset_config
    from dynadepth_core.training.checkpoint import save_checkpoint

    path = tmp_path / "derot.pt"
    save_checkpoint(path, build_model(preset_config("cpu", height=64, width=128, pose_derotate=True)), half=True)
    sim = simulate(n_frames=5)
    texture = (np.random.default_rng(5).random((64, 200, 3)) * 255).astype(np.uint8)

    def run(prepare: bool) -> tuple[list[EstimatorResult], list[bool]]:
        est = Estimator(EstimatorConfig(checkpoint=str(path), precision="fp32", backend="eager", T_cb=T_CB))
        rotations: list[bool] = []
        real_pose = est.runner.pose

        def spy(a, b, with_vg=False, rotation=None):  # type: ignore[no-untyped-def]
            rotations.append(rotation is not None)
            return real_pose(a, b, with_vg, rotation)

        est.runner.pose = spy  # type: ignore[method-assign]
        return _stream(est, sim, lambda k: np.ascontiguousarray(texture[:, 3 * k: 3 * k + 128]), prepare), rotations

    (plain, _), (ahead, rotations) = run(False), run(True)
    _assert_same(plain, ahead)
    assert rotations == [True] * 4
