"""rig.py: T_cb from a tf tree (chains, common ancestors) and from rig YAML files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.data.errors import RigError
from dynadepth_core.data.rig import TfTree, load_rig_yaml, rig_from_tf, rig_to_yaml_text, transform_inverse_np
from dynadepth_core.data.toy_bag import T_BASE_CAMERA, T_BASE_IMU


def _rz(a: float, p: list[float]) -> np.ndarray:
    t = np.eye(4)
    t[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    t[:3, 3] = p
    return t


def test_t_cb_from_tf_maps_imu_points_into_the_camera() -> None:
    rig = rig_from_tf([("base_link", "imu_link", T_BASE_IMU), ("base_link", "camera_optical_frame", T_BASE_CAMERA)])
    # the IMU origin seen from the camera: base coordinates (-0.3, 0.25, 0.9) vs camera at (0.8, 0, 1.65)
    # optical axes: x = -y_base, y = -z_base, z = x_base
    assert np.allclose(rig.T_cb[:3, 3], [-0.25, 0.75, -1.1])
    x_b = np.array([1.0, 2.0, 3.0, 1.0])
    assert np.allclose(rig.T_cb @ x_b, transform_inverse_np(T_BASE_CAMERA) @ T_BASE_IMU @ x_b)


def test_chains_and_common_ancestor() -> None:
    a, b, c = _rz(0.3, [1, 0, 0]), _rz(-0.2, [0, 2, 0]), _rz(0.1, [0, 0, 3])
    tree = TfTree([("base_link", "camera_link", a), ("camera_link", "camera_optical_frame", b),
                   ("base_link", "imu_link", c)])
    assert np.allclose(tree.lookup("camera_optical_frame", "imu_link"), transform_inverse_np(a @ b) @ c)
    assert np.allclose(tree.lookup("imu_link", "imu_link"), np.eye(4))
    with pytest.raises(RigError, match=r"frame 'lidar' is not in /tf_static .*base_link, camera_link"):
        tree.lookup("lidar", "imu_link")
    tree.add("map", "gps", np.eye(4))
    with pytest.raises(RigError, match="not connected"):
        tree.lookup("gps", "imu_link")


def test_rig_yaml_both_forms_and_errors(tmp_path: Path) -> None:
    rig = rig_from_tf([("base_link", "imu_link", T_BASE_IMU), ("base_link", "camera_optical_frame", T_BASE_CAMERA)])
    p = tmp_path / "rig.yaml"
    p.write_text(rig_to_yaml_text(rig))
    back = load_rig_yaml(p)
    assert np.allclose(back.T_cb, rig.T_cb, atol=1e-10) and back.T_base_imu is not None
    p.write_text(f"T_cb: {np.round(rig.T_cb, 15).tolist()}\ntime_offset_s: 0.002\n")
    assert np.allclose(load_rig_yaml(p).T_cb, rig.T_cb) and load_rig_yaml(p).time_offset_ns == 2_000_000
    p.write_text("T_cb: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\nextrinsic: 1\n")
    with pytest.raises(RigError, match=r"unknown key\(s\) \['extrinsic'\]"):
        load_rig_yaml(p)
    p.write_text("T_cb: [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n")
    with pytest.raises(RigError, match="not a proper rotation"):
        load_rig_yaml(p)
    p.write_text("T_base_imu: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n")
    with pytest.raises(RigError, match="needs T_cb, or both"):
        load_rig_yaml(p)
    with pytest.raises(RigError, match="cannot read rig file"):
        load_rig_yaml(tmp_path / "missing.yaml")
