"""Degradations, the static tf tree, ground-truth interpolation, stamp matching, training-curve CSVs."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dynadepth_core.evaluation.degrade import degrade_image
from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.gt import GroundTruthTrajectory, StampMatcher
from dynadepth_core.evaluation.report import read_training_curves
from dynadepth_core.evaluation.tf_tree import StaticTfTree


def _img() -> np.ndarray:
    return np.random.default_rng(0).integers(30, 220, size=(96, 320, 3), dtype=np.uint8)


def test_degradations_are_deterministic_and_do_what_they_say() -> None:
    img = _img()
    for kind in ("illumination", "moving-objects"):
        a, b = degrade_image(img, kind, 3, 7), degrade_image(img, kind, 3, 7)
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, degrade_image(img, kind, 3, 8))
        assert not np.array_equal(a, img)
    np.testing.assert_array_equal(degrade_image(img, "none", 0, 0), img)
    squares = degrade_image(img, "moving-objects", 0, 0)
    black = (squares == 0).all(axis=2)
    side = round(150 * np.sqrt((320 / 1242) * (96 / 375)))  # 150 px at KITTI size, scaled
    assert side * side <= black.sum() <= 3 * side * side  # three squares, possibly overlapping
    untouched = ~black
    np.testing.assert_array_equal(squares[untouched], img[untouched])
    with pytest.raises(EvaluationError, match="unknown degradation"):
        degrade_image(img, "rain", 0, 0)


def _transform(rotvec: list[float], trans: list[float]) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    t[:3, 3] = trans
    return t


def test_tf_tree_walks_the_chain_both_ways() -> None:
    t_base_imu = _transform([0.0, 0.0, 0.2], [-0.3, 0.2, 0.9])
    t_base_cam = _transform([-1.2, 0.0, -1.5], [0.8, 0.0, 1.6])
    t_cam_velo = _transform([0.1, 0.0, 0.0], [0.0, -0.1, -0.3])
    tree = StaticTfTree()
    tree.add("base_link", "imu_link", t_base_imu)
    tree.add("/base_link", "camera", t_base_cam)
    tree.add("camera", "velo", t_cam_velo)
    np.testing.assert_allclose(tree.lookup("camera", "imu_link"), np.linalg.inv(t_base_cam) @ t_base_imu, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("imu_link", "velo"),
                               np.linalg.inv(t_base_imu) @ t_base_cam @ t_cam_velo, atol=1e-12)
    np.testing.assert_array_equal(tree.lookup("camera", "camera"), np.eye(4))
    with pytest.raises(EvaluationError, match="no /tf_static chain from frame 'gps'"):
        tree.lookup("camera", "gps")


def test_ground_truth_interpolation_and_camera_offset() -> None:
    traj = GroundTruthTrajectory(T_child_cam=_transform([0, 0, 0], [0.0, 0.0, 1.0]))
    traj.add(0, _transform([0, 0, 0], [0, 0, 0]))
    traj.add(1_000_000_000, _transform([0, 0, np.pi / 2], [10, 0, 0]))
    traj.add(500_000_000, np.eye(4))  # out of order: ignored
    poses, valid = traj.camera_poses([500_000_000, 2_000_000_000])
    assert valid.tolist() == [True, False]
    np.testing.assert_allclose(poses[0, :3, 3], [5.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_matrix(poses[0, :3, :3]).as_rotvec(), [0, 0, np.pi / 4], atol=1e-12)


def test_stamp_matcher_pairs_within_tolerance() -> None:
    m = StampMatcher(tolerance_ns=10)
    assert m.add_pred(100, "p100") is None
    assert m.add_gt(105, "g105") == ("p100", "g105")
    assert m.add_gt(200, "g200") is None
    assert m.add_pred(230, "p230") is None
    m.finish()
    assert (m.dropped_preds, m.dropped_gts) == (1, 1)


def test_training_curves_are_read_tolerantly(tmp_path: Path) -> None:
    (tmp_path / "notes.csv").write_text("a,b\n1,2\n")
    log = "epoch,train_abs_rel,val/abs_rel,ego_cov_mean\n0,0.4,0.5,3\n1,0.3,nan,2\n2,,0.2,\n"
    (tmp_path / "log.csv").write_text(log)
    curves = read_training_curves(tmp_path)
    assert curves is not None
    assert curves["columns"] == {"abs_rel": "val/abs_rel", "variance": ["ego_cov_mean"]}
    assert curves["abs_rel"] == ([0.0, 2.0], [0.5, 0.2])
    assert curves["variance"]["ego_cov_mean"] == ([0.0, 1.0], [3.0, 2.0])
    assert read_training_curves(tmp_path / "missing") is None


def test_markdown_tables_from_result_files(tmp_path: Path) -> None:
    from dynadepth_core.evaluation.tables import main

    metrics = {k: 0.25 for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")}
    block = {"rpe_trans_m": 0.05, "rpe_rot_deg": 0.1, "ate_m": 1.5, "nees": 6.2,
             "within_sigma": {"1sigma": 0.7, "2sigma": 0.95, "3sigma": 1.0}}
    depth = {"median_scaled": metrics, "metric": metrics, "scale_ratio": {"mean": 1.02, "std": 0.07}}
    data = {"frames": 3, "depth": depth,
            "ego_motion": {"fused": block, "vision": block, "imu": {**block, "nees": None, "within_sigma": None}},
            "translation_uncertainty": {"vision": {"mean_abs_t_m": [0.02, 0.01, 0.8],
                                                   "mean_var_t_m2": [7.5, 5.2, 0.1]}}}
    (tmp_path / "dyna.json").write_text(json.dumps(data))
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([str(tmp_path / "dyna.json")]) == 0
    text = buf.getvalue()
    assert "| dyna | median-scaled | 1.020 ± 0.070 | 0.250 |" in text
    assert "| dyna | imu | 0.050 | 0.100 | 1.500 | – | – | – | – |" in text
    assert "| dyna | mean var t [m²] | 7.500 | 5.200 | 0.100 |" in text
    assert main([str(tmp_path / "missing.json")]) == 2
