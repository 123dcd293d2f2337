"""ROS message <-> numpy conversions for the node (our own cv_bridge replacement).

The PyPI ``cv-bridge`` is a broken ROS 1 copy (DESIGN.md section 7), so images are decoded here with
numpy views over the message buffer (no Python loops). Every function checks what a driver can get
wrong (encoding, ``step``, buffer size, endianness, zero focal length, NaN) and raises
:class:`~dynadepth_ros.errors.ConversionError` with a message that names the field and the fix.

Stamps are int ns (the header clock). Poses follow ``dynadepth_core.conventions``: ``T_ab`` maps
points of ``b`` into ``a``; 6x6 covariances inside the core are ordered ``[rotation, translation]``
and are reordered here to the ``geometry_msgs`` / REP 103 order ``[x, y, z, roll, pitch, yaw]``.
"""

from __future__ import annotations

import array
import math
import sys
from typing import Any

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, PointCloud2, PointField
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
_HOST_BIG_ENDIAN = sys.byteorder == "big"
MAX_FOCAL_PX = 1e6
"""Largest focal length / principal point offset accepted in CameraInfo [px]."""
MAX_GYRO_RAD_S = 1e3
MAX_ACCEL_M_S2 = 1e5
"""IMU readings beyond these (57,000 deg/s, 10,000 g) are not physical: the sample is rejected."""

# core [rot(0..2), trans(3..5)] -> ROS [x, y, z, roll, pitch, yaw]
_CORE_TO_ROS = np.array([3, 4, 5, 0, 1, 2])


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> int ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(stamp_ns: int) -> Time:
    """int ns -> ``builtin_interfaces/Time`` (negative stamps are clamped to 0)."""
    stamp_ns = max(int(stamp_ns), 0)
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def _buffer(data: Any) -> np.ndarray:
    """A uint8 view of a message's ``data`` (array.array, bytes or list)."""
    if isinstance(data, (bytes, bytearray, memoryview, array.array)):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8)


def _rows(data: Any, height: int, width: int, step: int, pixel_bytes: int, what: str) -> np.ndarray:
    """The (H, step) byte rows of an image buffer cut to (H, W*pixel_bytes), with the size checks."""
    if height <= 0 or width <= 0:
        raise ConversionError(f"{what} has zero size ({width}x{height}); the driver published an empty image")
    if step < width * pixel_bytes:
        raise ConversionError(
            f"{what} step {step} is smaller than width*bytes_per_pixel = {width}*{pixel_bytes}; "
            "the driver's step field is wrong"
        )
    buf = _buffer(data)
    if buf.size < step * height:
        raise ConversionError(
            f"{what} data has {buf.size} bytes but step*height = {step}*{height} = {step * height}; "
            "the message is truncated or its step/height are wrong"
        )
    return buf[: step * height].reshape(height, step)[:, : width * pixel_bytes]


def image_to_rgb(msg: Image) -> np.ndarray:
    """``sensor_msgs/Image`` (rgb8, bgr8, mono8, rgba8, bgra8) -> RGB ``(H, W, 3)`` uint8.

    For a tightly packed rgb8 image the result is a view of the message buffer (no copy).
    """
    encoding = msg.encoding
    if encoding not in _ENCODINGS:
        raise ConversionError(
            f"unsupported image encoding {encoding!r}; publish one of {', '.join(SUPPORTED_ENCODINGS)} "
            "(or set the parameter compressed: true for sensor_msgs/CompressedImage)"
        )
    channels, order = _ENCODINGS[encoding]
    rows = _rows(msg.data, int(msg.height), int(msg.width), int(msg.step), channels, f"{encoding} image")
    pixels = rows.reshape(int(msg.height), int(msg.width), channels)
    if order is None:
        return np.repeat(pixels, 3, axis=2)
    if order == (0, 1, 2) and channels == 3:
        return pixels if pixels.flags.c_contiguous else np.ascontiguousarray(pixels)
    return np.ascontiguousarray(pixels[:, :, list(order)])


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


def compressed_to_rgb(msg: CompressedImage) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` (jpeg or png, image_transport format strings) -> RGB (H, W, 3) uint8."""
    _compressed_kind(msg.format)
    buf = _buffer(msg.data)
    if buf.size == 0:
        raise ConversionError("compressed image has no data")
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None or bgr.size == 0:
        raise ConversionError(f"compressed image ({msg.format!r}, {buf.size} bytes) could not be decoded: corrupt data")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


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


def camera_info_to_K(msg: CameraInfo) -> tuple[np.ndarray, tuple[int, int]]:
    """``sensor_msgs/CameraInfo`` -> (K (3, 3) float64, (width, height) of the calibration).

    Raises ConversionError unless K is a pinhole matrix: finite, fx and fy in (0, 1e6] px, the
    principal point within 1e6 px, ``K[1, 0] = 0`` and last row ``[0, 0, 1]`` (a driver that fills
    K with garbage must not reach the network with it).
    """
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3).copy()
    fx, fy = K[0, 0], K[1, 1]
    if not np.all(np.isfinite(K)) or not (0 < fx <= MAX_FOCAL_PX and 0 < fy <= MAX_FOCAL_PX):
        raise ConversionError(
            f"CameraInfo has an invalid K (fx={fx}, fy={fy}); publish a calibrated camera_info"
        )
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0 or np.abs(K[:2, 2]).max() > MAX_FOCAL_PX:
        raise ConversionError(
            f"CameraInfo K {K.reshape(9).tolist()} is not a pinhole matrix [fx s cx; 0 fy cy; 0 0 1]"
        )
    return K, (int(msg.width), int(msg.height))


def K_for_image(K: np.ndarray, calib_wh: tuple[int, int], image_wh: tuple[int, int]) -> np.ndarray:
    """Scale intrinsics calibrated at ``calib_wh`` to an image of ``image_wh`` (both (width, height)).

    A (0, 0) calibration size means "same as the image" (CameraInfo leaves it unset sometimes).
    """
    if calib_wh[0] <= 0 or calib_wh[1] <= 0 or calib_wh == image_wh:
        return K
    sx, sy = image_wh[0] / calib_wh[0], image_wh[1] / calib_wh[1]
    out = K.copy()
    out[0, :] *= sx
    out[1, :] *= sy
    # Pixel centres: (u + 0.5) scales, so the principal point shifts by half a pixel each way.
    out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return out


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


def imu_to_arrays(msg: Imu) -> tuple[int, np.ndarray, np.ndarray]:
    """``sensor_msgs/Imu`` -> (stamp_ns, gyro (3,) rad/s, accel (3,) m/s^2 specific force), float64.

    Raises ConversionError when a value is NaN/inf or beyond any physical IMU's range
    (:data:`MAX_GYRO_RAD_S`, :data:`MAX_ACCEL_M_S2`).
    """
    # Plain float checks: this runs at the IMU rate (1 kHz and more), numpy reductions cost 10x more.
    w, a = msg.angular_velocity, msg.linear_acceleration
    g3, a3 = (w.x, w.y, w.z), (a.x, a.y, a.z)
    if not all(math.isfinite(v) for v in g3 + a3):
        raise ConversionError(f"IMU sample has non-finite values (gyro={g3}, accel={a3}); sample dropped")
    if max(map(abs, g3)) > MAX_GYRO_RAD_S or max(map(abs, a3)) > MAX_ACCEL_M_S2:
        raise ConversionError(
            f"IMU sample out of physical range (gyro={g3} rad/s, accel={a3} m/s^2); sample dropped"
        )
    return stamp_to_ns(msg.header.stamp), np.array(g3, dtype=np.float64), np.array(a3, dtype=np.float64)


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


def depth_image_to_array(msg: Image) -> np.ndarray:
    """32FC1 (metres) or 16UC1 (millimetres, 0 invalid) Image -> (H, W) float32 metres, NaN invalid."""
    dtype: np.dtype[Any]
    if msg.encoding == "32FC1":
        dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
    elif msg.encoding in ("16UC1", "mono16"):
        dtype = np.dtype(">u2" if msg.is_bigendian else "<u2")
    else:
        raise ConversionError(f"unsupported depth encoding {msg.encoding!r}; use 32FC1 (m) or 16UC1 (mm)")
    h, w = int(msg.height), int(msg.width)
    rows = _rows(msg.data, h, w, int(msg.step), dtype.itemsize, f"{msg.encoding} depth image")
    values = np.ascontiguousarray(rows).view(dtype).reshape(h, w).astype(np.float32)
    if dtype.kind == "u":
        values[values == 0] = np.nan
        values *= 1e-3
    return values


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


def pointcloud_to_xyz(msg: PointCloud2) -> np.ndarray:
    """The (N, 3) float32 x, y, z of a PointCloud2 written by :func:`depth_to_pointcloud`."""
    names = [f.name for f in msg.fields]
    if names[:3] != ["x", "y", "z"] or msg.point_step != 12:
        raise ConversionError(f"expected a packed x, y, z float32 cloud, got fields {names} step {msg.point_step}")
    dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
    return _buffer(msg.data).view(dtype).reshape(-1, 3).astype(np.float32)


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


def cov6_ros_to_core(flat: Any) -> np.ndarray:
    """The inverse of :func:`cov6_core_to_ros`: flat (36,) ROS order -> (6, 6) core order [rot, trans]."""
    ros = np.asarray(flat, dtype=np.float64).reshape(6, 6)
    inv = np.argsort(_CORE_TO_ROS)
    return ros[np.ix_(inv, inv)]


def rotation_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion ``[x, y, z, w]`` with w >= 0 (Shepperd's method)."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    # Pick the largest of (w, x, y, z) to divide by, for accuracy near 180 degrees.
    i = int(np.argmax([tr, m[0, 0], m[1, 1], m[2, 2]]))
    if i == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif i == 1:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif i == 2:
        s = 2.0 * np.sqrt(1.0 - m[0, 0] + m[1, 1] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - m[0, 0] - m[1, 1] + m[2, 2])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    quat = np.asarray(q)
    quat /= np.linalg.norm(quat)
    return quat if quat[3] >= 0 else -quat


def quat_to_rotation(q_xyzw: np.ndarray) -> np.ndarray:
    """Quaternion ``[x, y, z, w]`` (normalised here) -> rotation matrix (3, 3)."""
    x, y, z, w = np.asarray(q_xyzw, dtype=np.float64) / np.linalg.norm(q_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def transform_to_pose(T_ab: np.ndarray) -> Pose:
    """A (4, 4) transform -> ``geometry_msgs/Pose`` (the pose of frame b in frame a)."""
    T_ab = np.asarray(T_ab, dtype=np.float64)
    if T_ab.shape != (4, 4) or not np.all(np.isfinite(T_ab)):
        raise ConversionError(f"expected a finite (4, 4) transform, got shape {T_ab.shape}")
    q_xyzw = rotation_to_quat(T_ab[:3, :3])
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T_ab[:3, 3])
    q = pose.orientation
    q.x, q.y, q.z, q.w = (float(v) for v in q_xyzw)
    return pose


def pose_to_transform(pose: Pose) -> np.ndarray:
    """``geometry_msgs/Pose`` -> (4, 4) float64 transform."""
    q = pose.orientation
    out = np.eye(4)
    out[:3, :3] = quat_to_rotation(np.array([q.x, q.y, q.z, q.w]))
    out[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return out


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
