"""rclpy messages through the one conversion layer: the node's builders (dynadepth_ros.conversions) and the
core's decoders (dynadepth_core.data.convert, duck-typed), round trips per encoding and clean errors."""

from __future__ import annotations

import array

import numpy as np
import pytest
from geometry_msgs.msg import Pose
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu
from std_msgs.msg import Header

from dynadepth_core.data import convert as core
from dynadepth_core.data.errors import ConvertError as ConversionError
from dynadepth_core.evaluation.velodyne import pointcloud2_xyz
from dynadepth_core.geometry.so3_np import quat_to_matrix
from dynadepth_core.geometry.undistort import calibration_from_arrays, scaled_to_image
from dynadepth_ros import conversions as conv


def _rgb(h: int = 6, w: int = 5) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8"])
def test_colour_encodings_round_trip(encoding: str) -> None:
    rgb = _rgb()
    msg = conv.rgb_to_image(rgb, Header(frame_id="cam"), encoding)
    assert msg.step == 5 * (4 if "a" in encoding else 3)
    np.testing.assert_array_equal(core.image_msg_to_rgb(msg), rgb)


def test_bgr8_channel_order_is_swapped() -> None:
    msg = Image(height=1, width=1, encoding="bgr8", step=3)
    msg.data = array.array("B", [10, 20, 30])  # b g r
    assert core.image_msg_to_rgb(msg).tolist() == [[[30, 20, 10]]]


def test_mono8_replicates_to_three_channels() -> None:
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    msg = Image(height=3, width=4, encoding="mono8", step=4)
    msg.data = array.array("B", grey.tobytes())
    out = core.image_msg_to_rgb(msg)
    assert out.shape == (3, 4, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[:, :, c], grey)


def test_row_padding_is_ignored() -> None:
    rgb = _rgb(4, 3)
    padded = np.zeros((4, 3 * 3 + 7), np.uint8)
    padded[:, :9] = rgb.reshape(4, 9)
    msg = Image(height=4, width=3, encoding="rgb8", step=16)
    msg.data = array.array("B", padded.tobytes())
    np.testing.assert_array_equal(core.image_msg_to_rgb(msg), rgb)


def test_bad_step_size_and_encoding_raise_clean_errors() -> None:
    msg = conv.rgb_to_image(_rgb(), Header())
    msg.step = 10  # < 5 * 3
    with pytest.raises(ConversionError, match="step 10 is smaller than width"):
        core.image_msg_to_rgb(msg)
    msg = conv.rgb_to_image(_rgb(), Header())
    msg.height = 7  # data holds only 6 rows
    with pytest.raises(ConversionError, match="truncated"):
        core.image_msg_to_rgb(msg)
    msg = Image(height=0, width=4, encoding="rgb8", step=12)
    with pytest.raises(ConversionError, match="zero size"):
        core.image_msg_to_rgb(msg)
    msg = conv.rgb_to_image(_rgb(), Header())
    msg.encoding = "yuv422"
    with pytest.raises(ConversionError, match="encoding 'yuv422' is not supported"):
        core.image_msg_to_rgb(msg)


def test_png_round_trip_is_exact_and_jpeg_close() -> None:
    rgb = _rgb(16, 24)
    png = conv.rgb_to_compressed(rgb, Header(), "png")
    np.testing.assert_array_equal(core.compressed_to_rgb(png), rgb)
    smooth = np.broadcast_to(np.linspace(0, 255, 24, dtype=np.uint8)[None, :, None], (16, 24, 3)).copy()
    jpg = conv.rgb_to_compressed(smooth, Header(), "jpeg")
    jpg.format = "rgb8; jpeg compressed bgr8"  # image_transport's format string
    out = core.compressed_to_rgb(jpg)
    assert out.shape == (16, 24, 3)
    assert np.abs(out.astype(int) - smooth.astype(int)).mean() < 4.0


def test_corrupt_or_unknown_compressed_raise() -> None:
    msg = CompressedImage(format="jpeg")
    msg.data = array.array("B", b"\xff\xd8 not a jpeg at all")
    with pytest.raises(ConversionError, match="cannot decode"):
        core.compressed_to_rgb(msg)
    msg.format = "tiff"
    with pytest.raises(ConversionError, match="unsupported compressed image format 'tiff'"):
        core.compressed_to_rgb(msg)


def test_depth_32fc1_round_trip_keeps_nan_and_handles_big_endian() -> None:
    depth = np.array([[1.5, np.nan, 3.25], [80.0, 0.5, 12.0]], np.float32)
    msg = conv.depth_to_image(depth, Header(frame_id="cam"))
    assert msg.encoding == "32FC1" and msg.step == 12 and len(msg.data) == 24
    np.testing.assert_array_equal(core.depth_msg_to_m(msg), depth)
    big = Image(height=2, width=3, encoding="32FC1", step=12, is_bigendian=1)
    big.data = array.array("B", depth.astype(">f4").tobytes())
    np.testing.assert_array_equal(core.depth_msg_to_m(big), depth)
    mm = Image(height=1, width=2, encoding="16UC1", step=4)
    mm.data = array.array("B", np.array([0, 1500], "<u2").tobytes())
    out = core.depth_msg_to_m(mm)
    assert np.isnan(out[0, 0]) and out[0, 1] == pytest.approx(1.5)


def test_camera_info_K_and_zero_focal_length() -> None:
    K = np.array([[100.0, 0, 31.5], [0, 90.0, 15.5], [0, 0, 1]])
    info = conv.K_to_camera_info(K, 64, 32, Header())
    np.testing.assert_allclose(core.camera_info_K(info), K)
    calib = core.camera_info_calibration(info)
    assert (calib.width, calib.height) == (64, 32) and not calib.distorted
    half = scaled_to_image(calibration_from_arrays(K, 64, 32), (32, 16)).K
    assert half[0, 0] == pytest.approx(50.0) and half[0, 2] == pytest.approx(15.5)
    bad = CameraInfo()
    with pytest.raises(ConversionError, match="not a valid pinhole matrix"):
        core.camera_info_K(bad)
    absurd = conv.K_to_camera_info(np.diag([100.0, 4.7e305, 1.0]), 64, 32, Header())
    with pytest.raises(ConversionError, match="not a valid pinhole matrix"):
        core.camera_info_K(absurd)
    not_pinhole = conv.K_to_camera_info(np.array([[100.0, 0, 31.5], [0, 90.0, 15.5], [0.1, 0, 2]]), 64, 32, Header())
    with pytest.raises(ConversionError, match="not a valid pinhole matrix"):
        core.camera_info_K(not_pinhole)


def test_imu_arrays_and_non_finite() -> None:
    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
    msg.angular_velocity.x, msg.angular_velocity.z = 0.1, -0.2
    msg.linear_acceleration.z = 9.81
    stamp, gyro, accel = core.imu_msg_arrays(msg, validate=True)
    assert stamp == 12_000_000_345
    np.testing.assert_allclose(gyro, [0.1, 0.0, -0.2])
    np.testing.assert_allclose(accel, [0.0, 0.0, 9.81])
    msg.linear_acceleration.y = 1e300
    with pytest.raises(ConversionError, match="out of physical range"):
        core.imu_msg_arrays(msg, validate=True)
    msg.linear_acceleration.y = float("nan")
    with pytest.raises(ConversionError, match="non-finite"):
        core.imu_msg_arrays(msg, validate=True)


def test_stamp_round_trip() -> None:
    for ns in (0, 1, 999_999_999, 1_700_000_000_123_456_789):
        assert conv.stamp_to_ns(conv.ns_to_stamp(ns)) == ns


def test_covariance_reordered_to_rep103() -> None:
    # core [rx ry rz tx ty tz] variances 1..6 -> ROS [x y z roll pitch yaw] = 4 5 6 1 2 3
    cov = np.diag([1.0, 2, 3, 4, 5, 6])
    cov[0, 3] = cov[3, 0] = 0.5  # rot-x / trans-x correlation
    flat = conv.cov6_core_to_ros(cov)
    ros = flat.reshape(6, 6)
    np.testing.assert_allclose(np.diag(ros), [4, 5, 6, 1, 2, 3])
    assert ros[0, 3] == 0.5 and ros[3, 0] == 0.5


def test_pose_and_odometry_messages() -> None:
    angle = 0.3
    T = np.eye(4)
    T[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    T[:3, 3] = [1.0, -2.0, 0.5]
    pose = conv.transform_to_pose(T)
    assert isinstance(pose, Pose)
    assert pose.orientation.z == pytest.approx(np.sin(angle / 2)) and pose.orientation.w == pytest.approx(np.cos(0.15))
    q = pose.orientation
    np.testing.assert_allclose(quat_to_matrix(np.array([q.x, q.y, q.z, q.w])), T[:3, :3], atol=1e-12)
    twist = np.array([0.0, 0.0, 0.2, 3.0, 0.0, 0.0])  # [omega, v]
    odom = conv.odometry_msg(T, np.eye(6) * 0.01, twist, np.eye(6) * 0.02, Header(frame_id="odom"), "base_link")
    assert odom.child_frame_id == "base_link"
    assert odom.twist.twist.linear.x == 3.0 and odom.twist.twist.angular.z == pytest.approx(0.2)
    assert odom.pose.covariance[0] == pytest.approx(0.01)


def test_pointcloud_from_depth_backprojects() -> None:
    K = np.array([[10.0, 0, 1.0], [0, 10.0, 1.0], [0, 0, 1]])
    depth = np.full((3, 3), 2.0, np.float32)
    depth[0, 0] = np.nan
    cloud = conv.depth_to_pointcloud(depth, K, Header(frame_id="cam"), stride=1)
    xyz = pointcloud2_xyz(cloud)
    assert xyz.shape == (8, 3)
    # pixel (u=2, v=2) at 2 m -> x = (2 - 1) / 10 * 2 = 0.2
    assert any(np.allclose(p, [0.2, 0.2, 2.0]) for p in xyz)


def test_colorize_marks_invalid_black() -> None:
    depth = np.array([[1.0, np.nan], [10.0, 80.0]], np.float32)
    rgb = conv.colorize_depth(depth)
    assert rgb.shape == (2, 2, 3) and rgb.dtype == np.uint8
    assert rgb[0, 1].tolist() == [0, 0, 0]
    assert rgb[0, 0].sum() > rgb[1, 1].sum()  # near is brighter (magma)


@pytest.mark.parametrize(("encoding", "dtype", "channels"), [("mono16", "<u2", 1), ("16UC1", ">u2", 1),
                                                             ("8UC3", "u1", 3), ("mono8", "u1", 1)])
def test_node_accepts_what_replay_accepts(encoding: str, dtype: str, channels: int) -> None:
    """The encodings replay/eval read from bags decode from rclpy messages too (one layer)."""
    pix = (np.arange(2 * 3 * channels).reshape(2, 3, channels) * 4000 % 65535).astype(dtype)
    msg = Image(height=2, width=3, encoding=encoding, step=3 * channels * pix.itemsize, is_bigendian=int(">" in dtype))
    msg.data = array.array("B", pix.tobytes())
    rgb = core.image_msg_to_rgb(msg)
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    expected = (pix.astype(np.uint16) >> 8).astype(np.uint8) if pix.itemsize == 2 else pix
    np.testing.assert_array_equal(rgb[..., 0], expected[..., 0])
