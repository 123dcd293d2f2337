"""A ROS 1 bag laid out like `kitti2bag`'s output (written with rosbags' rosbag1 writer) is evaluated
with the shipped mapping: camera/IMU/lidar topics, ground-truth poses from /tf, 10 Hz IMU warning."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from dynadepth_core.data.toy_bag import T_BASE_CAMERA, toy_image, toy_K, toy_pose
from dynadepth_core.evaluation import runner as runner_mod
from dynadepth_core.evaluation.runner import EvalOptions, run_evaluation
from dynadepth_core.evaluation.summary import summarize
from tests.core.evaluation.oracle import SPEC, T_BASE_VELO, OracleEstimator, toy_scan

TS = get_typestore(Stores.ROS1_NOETIC)
# the Noetic store lacks tf2_msgs; kitti2bag bags carry its definition
TS.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
CAMERA = "camera_color_left"


def _header(stamp: int, frame: str, seq: int = 0) -> Any:
    t = TS.types["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
    return TS.types["std_msgs/msg/Header"](seq=seq, stamp=t, frame_id=frame)


def _tf(stamp: int, parent: str, child: str, t_pc: np.ndarray) -> Any:
    q = Rotation.from_matrix(t_pc[:3, :3]).as_quat()
    transform = TS.types["geometry_msgs/msg/Transform"](
        translation=TS.types["geometry_msgs/msg/Vector3"](x=t_pc[0, 3], y=t_pc[1, 3], z=t_pc[2, 3]),
        rotation=TS.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    return TS.types["geometry_msgs/msg/TransformStamped"](
        header=_header(stamp, parent), child_frame_id=child, transform=transform
    )


def _tf_msg(transforms: list[Any]) -> Any:
    return TS.types["tf2_msgs/msg/TFMessage"](transforms=transforms)


def _scan() -> np.ndarray:
    return toy_scan(SPEC).astype(np.float32)


def _cloud(stamp: int) -> Any:
    pts = np.concatenate([_scan(), np.zeros((len(_scan()), 1), np.float32)], axis=1)
    field = TS.types["sensor_msgs/msg/PointField"]
    fields = [field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z", "i"))]
    return TS.types["sensor_msgs/msg/PointCloud2"](
        header=_header(stamp, "velo_link"), height=1, width=len(pts), fields=fields, is_bigendian=False,
        point_step=16, row_step=16 * len(pts), data=pts.view(np.uint8).reshape(-1), is_dense=True,
    )


def _image(stamp: int, k: int) -> Any:
    rgb = toy_image(SPEC, k)
    return TS.types["sensor_msgs/msg/Image"](
        header=_header(stamp, CAMERA, k), height=SPEC.height, width=SPEC.width, encoding="rgb8", is_bigendian=0,
        step=3 * SPEC.width, data=rgb.reshape(-1),
    )


def _info(stamp: int) -> Any:
    K = toy_K(SPEC.width, SPEC.height)
    P = np.concatenate([K, np.zeros((3, 1))], axis=1)
    roi = TS.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return TS.types["sensor_msgs/msg/CameraInfo"](
        header=_header(stamp, CAMERA), height=SPEC.height, width=SPEC.width, distortion_model="plumb_bob",
        D=np.zeros(5), K=K.reshape(-1), R=np.eye(3).reshape(-1), P=P.reshape(-1), binning_x=0, binning_y=0, roi=roi,
    )


def _imu(stamp: int) -> Any:
    vec = TS.types["geometry_msgs/msg/Vector3"]
    return TS.types["sensor_msgs/msg/Imu"](
        header=_header(stamp, "imu_link"), orientation=TS.types["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1),
        orientation_covariance=np.zeros(9), angular_velocity=vec(x=0.0, y=0.0, z=SPEC.yaw_rate_rad_s),
        angular_velocity_covariance=np.zeros(9), linear_acceleration=vec(x=0.0, y=3.0, z=9.81),
        linear_acceleration_covariance=np.zeros(9),
    )


@pytest.fixture(scope="module")
def kitti2bag_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ros1") / "kitti_2011_09_26_drive_0001_synced.bag"
    with Ros1Writer(path) as w:
        def conn(topic: str, msgtype: str) -> Any:
            return w.add_connection(topic, msgtype, typestore=TS)

        c_static, c_tf = conn("/tf_static", "tf2_msgs/msg/TFMessage"), conn("/tf", "tf2_msgs/msg/TFMessage")
        c_img = conn("/kitti/camera_color_left/image_raw", "sensor_msgs/msg/Image")
        c_info = conn("/kitti/camera_color_left/camera_info", "sensor_msgs/msg/CameraInfo")
        c_imu, c_velo = conn("/kitti/oxts/imu", "sensor_msgs/msg/Imu"), conn("/kitti/velo/pointcloud",
                                                                             "sensor_msgs/msg/PointCloud2")
        t0 = SPEC.t0_ns
        static = _tf_msg([_tf(t0, "base_link", "imu_link", np.eye(4)), _tf(t0, "base_link", CAMERA, T_BASE_CAMERA),
                          _tf(t0, "base_link", "velo_link", T_BASE_VELO)])
        w.write(c_static, t0, TS.serialize_ros1(static, "tf2_msgs/msg/TFMessage"))
        for k in range(SPEC.frames):
            stamp = t0 + k * 100_000_000
            pose, _ = toy_pose(SPEC, np.array([k * 0.1]))
            w.write(c_tf, stamp, TS.serialize_ros1(_tf_msg([_tf(stamp, "world", "base_link", pose[0])]),
                                                   "tf2_msgs/msg/TFMessage"))
            w.write(c_imu, stamp, TS.serialize_ros1(_imu(stamp), "sensor_msgs/msg/Imu"))
            w.write(c_img, stamp, TS.serialize_ros1(_image(stamp, k), "sensor_msgs/msg/Image"))
            w.write(c_info, stamp, TS.serialize_ros1(_info(stamp), "sensor_msgs/msg/CameraInfo"))
            w.write(c_velo, stamp + 2_000_000, TS.serialize_ros1(_cloud(stamp + 2_000_000),
                                                                 "sensor_msgs/msg/PointCloud2"))
    return path


def test_kitti2bag_ros1_layout_is_evaluated(kitti2bag_bag: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner_mod, "_make_estimator", lambda options, ctx: OracleEstimator())
    run = run_evaluation(EvalOptions(bag=kitti2bag_bag, progress=False, crop="none"))
    summary = summarize(run)
    assert summary["frames"] == SPEC.frames
    assert summary["depth"]["gt_kind"] == "lidar" and summary["depth"]["images"] == SPEC.frames
    assert summary["depth"]["metric"]["abs_rel"] == pytest.approx(0.0, abs=1e-5)
    fused = summary["ego_motion"]["fused"]
    assert fused["intervals"] == SPEC.frames - 1
    # ground truth from /tf world->base_link at the frame stamps, camera via /tf_static
    assert fused["rpe_trans_m"] == pytest.approx(0.0, abs=1e-6)
    assert fused["rpe_rot_deg"] == pytest.approx(0.0, abs=1e-4)
    assert any("10 Hz" in w for w in summary["warnings"])  # the low-rate IMU of the kitti2bag layout
