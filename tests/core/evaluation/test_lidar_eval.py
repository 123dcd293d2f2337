"""A KITTI-like bag (camera_02 topics, lidar scans, no depth image): eval finds the topics and
projects the scans; with an oracle depth the metric error is zero."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.data.bag_writer import (
    CAMERA_INFO,
    IMAGE,
    ODOMETRY,
    TF_MESSAGE,
    BagWriter,
    camera_info_msg,
    image_msg,
    odometry_msg,
    tf_static_msg,
)
from dynadepth_core.data.kitti.velodyne import POINT_CLOUD2, point_cloud2_msg
from dynadepth_core.data.toy_bag import T_BASE_CAMERA, ToyBagSpec, toy_depth, toy_image, toy_K
from dynadepth_core.evaluation import runner as runner_mod
from dynadepth_core.evaluation.runner import EvalOptions, run_evaluation
from dynadepth_core.evaluation.summary import summarize
from tests.core.evaluation.oracle import T_BASE_VELO, OracleEstimator, toy_scan

SPEC = ToyBagSpec(frames=4, width=64, height=32)
def _scan() -> np.ndarray:
    """The toy depth in the lidar frame with intensity 0.5, (N, 4)."""
    x_velo = toy_scan(SPEC)
    return np.concatenate([x_velo, np.full((len(x_velo), 1), 0.5)], axis=1)


@pytest.fixture(scope="module")
def kitti_like_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lidar") / "bag"
    K = toy_K(SPEC.width, SPEC.height)
    with BagWriter(out, storage="mcap", distro="humble") as bag:
        ts = bag.typestore
        t0 = SPEC.t0_ns
        bag.write("/tf_static", TF_MESSAGE, t0, tf_static_msg(
            [(t0, "base_link", "camera_02_optical_frame", T_BASE_CAMERA), (t0, "base_link", "velodyne", T_BASE_VELO)],
            ts))
        for k in range(SPEC.frames):
            stamp = t0 + k * 100_000_000
            frame = "camera_02_optical_frame"
            bag.write("/camera_02/image_raw", IMAGE, stamp, image_msg(stamp, frame, toy_image(SPEC, k), ts))
            bag.write("/camera_02/camera_info", CAMERA_INFO, stamp,
                      camera_info_msg(stamp, frame, K, SPEC.width, SPEC.height, typestore=ts))
            # lidar stamped 3 ms after the camera, as KITTI's are not identical
            bag.write("/velodyne_points", POINT_CLOUD2, stamp + 3_000_000,
                      point_cloud2_msg(stamp + 3_000_000, "velodyne", _scan(), ts))
            bag.write("/ground_truth/odom", ODOMETRY, stamp, odometry_msg(
                stamp, "odom", "base_link", [10.0 * k * 0.1, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                [10.0, 0.0, 0.0], [0.0, 0.0, 0.0], typestore=ts))
    return out


def test_lidar_ground_truth_is_projected_and_matched(kitti_like_bag: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner_mod, "_make_estimator", lambda options, ctx: OracleEstimator())
    run = run_evaluation(EvalOptions(bag=kitti_like_bag, progress=False, crop="none"))
    summary = summarize(run)
    assert summary["depth"]["gt_kind"] == "lidar"
    assert summary["depth"]["images"] == SPEC.frames
    assert summary["depth"]["metric"]["abs_rel"] == pytest.approx(0.0, abs=1e-5)
    assert summary["depth"]["scale_ratio"]["mean"] == pytest.approx(1.0, abs=1e-5)
    assert any("lidar scans of /velodyne_points" in w for w in summary["warnings"])
    assert any("using the camera topic /camera_02/image_raw" in w for w in summary["warnings"])
    sample = run.samples[0]
    assert sample.gt is not None
    assert np.isfinite(sample.gt).sum() == np.isfinite(toy_depth(SPEC)).sum()
