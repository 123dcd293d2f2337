"""Short soak over real DDS (CI): depth_node in a subprocess, camera 30 Hz (64x32) + IMU 1 kHz for 20 s,
with broken images / CameraInfo / NaN IMU mixed in. The long version is ``benchmarks/soak_node.py``."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.soak_node import SoakResult, run_soak
from tests.conftest import make_ros_env


@pytest.fixture(scope="module")
def soak(tmp_path_factory: pytest.TempPathFactory) -> SoakResult:
    return run_soak(duration_s=20.0, camera_hz=30.0, imu_hz=1000.0, width=64, height=32, bad_every=50,
                    env=make_ros_env(), workdir=tmp_path_factory.mktemp("soak"))


def test_node_survives_full_rate_with_bad_input_and_loses_no_imu(soak: SoakResult) -> None:
    d = soak.diagnostics
    assert soak.node_alive, soak.node_log_tail
    # a reliable writer blocks (and we retry) when the node is > 20000 samples behind: not on a 20 s run
    assert soak.imu_sent >= 15_000 and soak.bad_imu_sent == soak.imu_sent // 1000
    assert soak.imu_lost == 0, d  # every good sample reached the estimator (reliable IMU, no unbounded queue)
    assert d["bad_imu"] == str(soak.bad_imu_sent)  # every NaN sample counted
    # stale-dropped frames are never decoded, so how many bad ones get counted depends on the machine load
    assert 0 <= int(d.get("bad_image", "0")) <= soak.bad_images_sent
    assert 1 <= int(d.get("bad_camera_info", "0")) <= soak.bad_camera_info_sent
    assert "bad_internal" not in d, soak.node_log_tail
    assert soak.depth_received >= 20, d  # depth keeps flowing for the good frames
    # images are best effort (sensor-data QoS, depth 5): a loaded machine may drop some in DDS
    assert int(d["frames_received"]) >= soak.images_sent // 2
    # one warning per kind at most every 10 s: 20 s -> at most 3 lines of each kind
    for kind in ("image", "camera_info", "imu"):
        assert soak.node_log_tail.count(f"[{kind}]") <= 3, soak.node_log_tail


def test_memory_is_bounded(soak: SoakResult) -> None:
    rss = np.array(soak.rss_mb)
    assert np.isfinite(rss).all() and len(rss) >= 15
    assert soak.rss_growth_mb < 40.0, rss  # after warm-up: bounded buffers only (no growing queue)
    assert int(soak.diagnostics["estimator_frames_dropped"]) >= 0


def test_no_spurious_resets_on_a_monotonic_stream(soak: SoakResult) -> None:
    assert soak.diagnostics["filter_resets"] == "0", soak.diagnostics


def test_imu_lagging_the_images_is_not_a_clock_jump() -> None:
    """Reproducer of the spurious reset without DDS: IMU delivered 1 s behind the images."""
    from dynadepth_core.estimator import Estimator
    from dynadepth_core.estimator.config import RANDOM_CHECKPOINT, EstimatorConfig

    est = Estimator(EstimatorConfig(checkpoint=RANDOM_CHECKPOINT, device="cpu", precision="fp32",
                                    input_size=(64, 64), random_preset="cpu"))
    K = np.array([[38.4, 0, 31.5], [0, 38.4, 15.5], [0, 0, 1.0]])
    t0 = 10**12
    est.submit_image(t0 + 1_000_000_000, np.zeros((32, 64, 3), np.uint8), K)  # the image arrives first
    for i in range(100):  # then the IMU of the second before it, in order
        est.feed_imu(t0 + i * 10_000_000, np.zeros(3), np.array([0.0, -9.81, 0.0]))
    est.feed_imu(t0 + 1_010_000_000, np.zeros(3), np.array([0.0, -9.81, 0.0]))
    results = est.poll() + est.flush()
    assert est.stats.resets == 0, est.stats.last_reset_reason
    assert not any(r.flags.reset and r.flags.reset_reason for r in results)
    assert est.stats.imu_rejected == 0
