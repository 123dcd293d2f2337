"""numpy -> rclpy messages: what the node publishes (our own cv_bridge replacement, building side).

Decoding incoming messages (images of every encoding, CameraInfo, IMU, with their checks) is the
core's one conversion layer, :mod:`dynadepth_core.data.convert`, which reads rclpy and rosbags
messages alike. Here: images, compressed images, depth, CameraInfo, point clouds, poses and
odometry built from arrays; errors are :class:`~dynadepth_ros.errors.ConversionError`.

Stamps are int ns (the header clock). Poses follow ``dynadepth_core.conventions``: ``T_ab`` maps
points of ``b`` into ``a``; 6x6 covariances inside the core are ordered ``[rotation, translation]``
and are reordered here to the ``geometry_msgs`` / REP 103 order ``[x, y, z, roll, pitch, yaw]``.
"""

from __future__ import annotations

import array
import sys

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField
from std_msgs.msg import Header

from dynadepth_ros.errors import ConversionError

# encoding -> (channels, channel order giving RGB; None for mono)
_ENCODINGS: dict[str, tuple[int, tuple[int, int, int] | None]] = {
    "rgb8": (3, (0, 1, 2)),
    "bgr8": (3, (2, 1, 0)),
    "rgba8": (4, (0, 1, 2)),
    "bgra8": (4, (2, 1, 0)),
    "mono8": (1, None),
}
SUPPORTED_ENCODINGS = tuple(_ENCODINGS)
"""Encodings :func:`rgb_to_image` writes (every decodable one: ``dynadepth_core.data.convert``)."""
_HOST_BIG_ENDIAN = sys.byteorder == "big"

# core [rot(0..2), trans(3..5)] -> ROS [x, y, z, roll, pitch, yaw]
_CORE_TO_ROS = np.array([3, 4, 5, 0, 1, 2])


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> int ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(stamp_ns: int) -> Time:
    """int ns -> ``builtin_interfaces/Time`` (negative stamps are clamped to 0)."""
    stamp_ns = max(int(stamp_ns), 0)
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def rgb_to_image(rgb: np.ndarray, header: Header | None = None, encoding: str = "rgb8") -> Image:
    """RGB ``(H, W, 3)`` uint8 -> ``sensor_msgs/Image`` in ``encoding`` (one copy into the message)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ConversionError(f"expected an (H, W, 3) uint8 RGB array, got {rgb.shape} {rgb.dtype}")
    if encoding not in _ENCODINGS:
        raise ConversionError(f"unsupported image encoding {encoding!r}; use one of {', '.join(SUPPORTED_ENCODINGS)}")
    channels, order = _ENCODINGS[encoding]
    if order is None:
        pixels = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    elif channels == 3:
        pixels = rgb[:, :, list(order)]
    else:
        pixels = np.concatenate([rgb[:, :, list(order)], np.full((*rgb.shape[:2], 1), 255, np.uint8)], axis=2)
    pixels = np.ascontiguousarray(pixels)
    msg = Image(header=header or Header(), height=rgb.shape[0], width=rgb.shape[1], encoding=encoding)
    msg.is_bigendian = 0
    msg.step = rgb.shape[1] * channels
    msg.data = array.array("B", pixels.tobytes())
    return msg


def _compressed_kind(fmt: str) -> str:
    text = fmt.lower()
    if "compresseddepth" in text:
        raise ConversionError(f"compressed format {fmt!r} is a depth stream; subscribe to the colour image instead")
    if "jpeg" in text or "jpg" in text:
        return "jpeg"
    if "png" in text:
        return "png"
    raise ConversionError(f"unsupported compressed image format {fmt!r}; publish jpeg or png")


def rgb_to_compressed(
    rgb: np.ndarray, header: Header | None = None, fmt: str = "jpeg", quality: int = 95
) -> CompressedImage:
    """RGB (H, W, 3) uint8 -> ``sensor_msgs/CompressedImage`` (``fmt`` jpeg or png)."""
    kind = _compressed_kind(fmt)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if kind == "jpeg" else []
    ok, enc = cv2.imencode(".jpg" if kind == "jpeg" else ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ConversionError(f"OpenCV could not encode a {rgb.shape} image as {kind}")
    msg = CompressedImage(header=header or Header(), format=kind)
    msg.data = array.array("B", enc.tobytes())
    return msg


def K_to_camera_info(K: np.ndarray, width: int, height: int, header: Header | None = None) -> CameraInfo:
    """A pinhole, distortion-free CameraInfo for an image of (width, height) with intrinsics K (3, 3)."""
    msg = CameraInfo(header=header or Header(), width=int(width), height=int(height), distortion_model="plumb_bob")
    msg.k = np.asarray(K, dtype=np.float64).reshape(9)
    msg.d = array.array("d", [0.0] * 5)
    msg.r = np.eye(3).reshape(9)
    proj = np.zeros((3, 4))
    proj[:, :3] = K
    msg.p = proj.reshape(12)
    return msg


def depth_to_image(depth: np.ndarray, header: Header) -> Image:
    """Metric depth (H, W) float32 (NaN invalid) -> 32FC1 ``sensor_msgs/Image`` (host byte order).

    The array's bytes are copied once, straight into the message buffer.
    """
    if depth.ndim != 2:
        raise ConversionError(f"expected an (H, W) depth array, got shape {depth.shape}")
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    msg = Image(header=header, height=depth.shape[0], width=depth.shape[1], encoding="32FC1")
    msg.is_bigendian = int(_HOST_BIG_ENDIAN)
    msg.step = depth.shape[1] * 4
    data = array.array("B")
    data.frombytes(depth.data.cast("B"))
    msg.data = data
    return msg


def colorize_depth(depth: np.ndarray, min_depth: float = 0.5, max_depth: float = 80.0) -> np.ndarray:
    """Depth (H, W) metres -> RGB (H, W, 3) uint8 preview (inverse depth, magma; invalid black)."""
    inv = 1.0 / np.clip(np.nan_to_num(depth, nan=np.inf), min_depth, max_depth)
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    level = ((inv - lo) / (hi - lo) * 255.0).astype(np.uint8)
    bgr = cv2.applyColorMap(level, cv2.COLORMAP_MAGMA)
    bgr[~np.isfinite(depth)] = 0
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def depth_to_pointcloud(depth: np.ndarray, K: np.ndarray, header: Header, stride: int = 1) -> PointCloud2:
    """Depth (H, W) metres + K (3, 3) -> unorganised PointCloud2 (x, y, z float32) of the valid pixels.

    Points are in the depth image's (optical) frame; every ``stride``-th pixel in both directions.
    """
    if depth.ndim != 2 or K.shape != (3, 3):
        raise ConversionError(f"expected depth (H, W) and K (3, 3), got {depth.shape} and {K.shape}")
    sub = depth[::stride, ::stride]
    v, u = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
    valid = np.isfinite(sub) & (sub > 0)
    z = sub[valid]
    x = (u[valid] - K[0, 2]) / K[0, 0] * z
    y = (v[valid] - K[1, 2]) / K[1, 1] * z
    xyz = np.stack([x, y, z], axis=1).astype(np.float32)
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate("xyz")]
    msg = PointCloud2(header=header, height=1, width=int(xyz.shape[0]), fields=fields)
    msg.is_bigendian = _HOST_BIG_ENDIAN
    msg.point_step = 12
    msg.row_step = 12 * int(xyz.shape[0])
    msg.is_dense = True
    data = array.array("B")
    data.frombytes(xyz.data.cast("B"))
    msg.data = data
    return msg


def cov6_core_to_ros(cov: np.ndarray) -> np.ndarray:
    """A (6, 6) covariance in core order [rot, trans] -> the flat (36,) ROS order [x y z roll pitch yaw].

    The rotation block is the covariance of the tangent-space rotation error; for the small
    uncertainties of odometry it equals the roll/pitch/yaw covariance REP 103 asks for. The result is
    symmetrised so numerical noise never makes it asymmetric.
    """
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape != (6, 6):
        raise ConversionError(f"expected a (6, 6) covariance, got {cov.shape}")
    ros = cov[np.ix_(_CORE_TO_ROS, _CORE_TO_ROS)]
    return (0.5 * (ros + ros.T)).reshape(36)


def transform_to_pose(T_ab: np.ndarray) -> Pose:
    """A (4, 4) transform -> ``geometry_msgs/Pose`` (the pose of frame b in frame a)."""
    T_ab = np.asarray(T_ab, dtype=np.float64)
    if T_ab.shape != (4, 4) or not np.all(np.isfinite(T_ab)):
        raise ConversionError(f"expected a finite (4, 4) transform, got shape {T_ab.shape}")
    # imported here: the geometry package imports torch, which the bag player must not pay for
    from dynadepth_core.geometry.so3_np import matrix_to_quat

    q_xyzw = matrix_to_quat(T_ab[:3, :3])
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T_ab[:3, 3])
    q = pose.orientation
    q.x, q.y, q.z, q.w = (float(v) for v in q_xyzw)
    return pose


def pose_with_covariance_msg(T_ab: np.ndarray, cov_core: np.ndarray, header: Header) -> PoseWithCovarianceStamped:
    """(4, 4) transform + (6, 6) core-order covariance -> ``PoseWithCovarianceStamped`` in ``header.frame_id``."""
    msg = PoseWithCovarianceStamped(header=header)
    msg.pose.pose = transform_to_pose(T_ab)
    msg.pose.covariance = cov6_core_to_ros(cov_core)
    return msg


def odometry_msg(
    T_odom_base: np.ndarray,
    cov_pose_core: np.ndarray,
    twist_base: np.ndarray,
    cov_twist_core: np.ndarray,
    header: Header,
    child_frame_id: str,
) -> Odometry:
    """REP 105 odometry: pose of ``child_frame_id`` (base_link) in ``header.frame_id`` (odom).

    twist_base (6,) is ``[angular (rad/s), linear (m/s)]`` in the child frame (core order, like the
    covariance); the message carries it linear first (``geometry_msgs/Twist``), covariance
    ``[vx vy vz wx wy wz]``.
    """
    twist_base = np.asarray(twist_base, dtype=np.float64).reshape(6)
    msg = Odometry(header=header, child_frame_id=child_frame_id)
    msg.pose.pose = transform_to_pose(T_odom_base)
    msg.pose.covariance = cov6_core_to_ros(cov_pose_core)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    ang.x, ang.y, ang.z = (float(v) for v in twist_base[:3])
    lin.x, lin.y, lin.z = (float(v) for v in twist_base[3:])
    msg.twist.covariance = cov6_core_to_ros(cov_twist_core)
    return msg
