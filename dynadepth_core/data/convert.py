"""ROS messages -> numpy arrays: the project's one conversion layer. No cv_bridge (DESIGN.md section 7).

Duck-typed: rosbags messages (ROS 1 and ROS 2; field names differ only in CameraInfo ``K``/``k``) and
rclpy messages alike, so ``replay``, ``eval``, training (``BagDataset``) and the node share one set of
encodings (``mono8``, ``mono16``, ``16UC1``, ``8UC1``, ``8UC3``, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``,
png/jpeg ``CompressedImage``) and one set of checks (sizes, steps, K, IMU ranges). Building rclpy
messages is the node's side (:mod:`dynadepth_ros.conversions`).
Row padding (``step > width * bytes_per_pixel``) and big-endian 16/32-bit data are handled with
array views, no Python loops over pixels.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from dynadepth_core.data.bag_reader import header_stamp_ns
from dynadepth_core.data.errors import ConvertError
from dynadepth_core.geometry.so3_np import quat_to_matrix
from dynadepth_core.geometry.undistort import CameraCalibration, calibration_from_arrays

_F = TypeVar("_F", bound=Callable[..., Any])


def _expects(kind: str) -> Callable[[_F], _F]:
    """Turn the AttributeError/TypeError of a message of the wrong type into a ConvertError naming it."""

    def wrap(fn: _F) -> _F:
        @functools.wraps(fn)
        def inner(msg: Any, *args: Any, **kwargs: Any) -> Any:
            try:
                return fn(msg, *args, **kwargs)
            except (AttributeError, TypeError) as err:
                raise ConvertError(
                    f"expected a {kind} message, got {type(msg).__name__} ({err}); check the topic names"
                ) from err

        return inner  # type: ignore[return-value]

    return wrap


MAX_FOCAL_PX = 1e6
"""Largest focal length / principal point coordinate [px] a CameraInfo may carry."""
MAX_GYRO_RAD_S = 1e3
"""Largest angular rate [rad/s] a real IMU reports (validated IMU samples beyond it are dropped)."""
MAX_ACCEL_M_S2 = 1e5
"""Largest specific force [m/s^2] a real IMU reports."""

# encoding -> (channels, numpy dtype of one channel)
_ENCODINGS: dict[str, tuple[int, str]] = {
    "rgb8": (3, "u1"),
    "bgr8": (3, "u1"),
    "rgba8": (4, "u1"),
    "bgra8": (4, "u1"),
    "mono8": (1, "u1"),
    "8UC1": (1, "u1"),
    "8UC3": (3, "u1"),
    "mono16": (1, "u2"),
    "16UC1": (1, "u2"),
    "32FC1": (1, "f4"),
}
SUPPORTED_ENCODINGS = tuple(_ENCODINGS)


@_expects("sensor_msgs/Image")
def image_array(msg: Any) -> np.ndarray:
    """The pixels of a sensor_msgs/Image as ``(H, W, C)`` in the message's own encoding and dtype."""
    enc = str(msg.encoding)
    if enc not in _ENCODINGS:
        raise ConvertError(f"image encoding {enc!r} is not supported: use one of {', '.join(_ENCODINGS)}")
    channels, kind = _ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    row_bytes = w * channels * dtype.itemsize
    if h <= 0 or w <= 0:
        raise ConvertError(f"{enc} image has zero size ({w}x{h}): the camera driver sent an empty frame")
    if step < row_bytes:
        raise ConvertError(
            f"{enc} image {w}x{h}: step {step} is smaller than width x bytes per pixel = {row_bytes}: "
            "the message's step field is wrong"
        )
    data = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    if data.size < h * step:
        raise ConvertError(
            f"{enc} image {w}x{h} with step {step} needs {h * max(step, row_bytes)} bytes, got {data.size}: "
            "the message is truncated or its step field is wrong"
        )
    rows = data[: h * step].reshape(h, step)[:, :row_bytes]
    pix = np.ascontiguousarray(rows).view(dtype).reshape(h, w, channels)
    return pix.astype(dtype.newbyteorder("="), copy=False)


@_expects("sensor_msgs/Image")
def image_msg_to_rgb(msg: Any) -> np.ndarray:
    """sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8, mono16/16UC1) -> ``(H, W, 3) uint8`` RGB.

    16-bit images keep their 8 most significant bits (a 16-bit camera image shown as 8-bit).
    """
    enc = str(msg.encoding)
    if enc == "32FC1":
        raise ConvertError("a 32FC1 image is a depth/float image, not a colour image: use depth_msg_to_m")
    pix = image_array(msg)
    if pix.dtype == np.uint16:
        pix = np.right_shift(pix, 8).astype(np.uint8)
    if enc in ("bgr8", "bgra8"):
        return np.ascontiguousarray(pix[..., 2::-1])
    if pix.shape[2] == 1:
        return np.repeat(pix, 3, axis=2)
    return np.ascontiguousarray(pix[..., :3])


@_expects("sensor_msgs/CompressedImage")
def compressed_to_rgb(msg: Any) -> np.ndarray:
    """sensor_msgs/CompressedImage (png/jpeg, colour or grey, 8/16 bit) -> ``(H, W, 3) uint8`` RGB."""
    import cv2

    fmt = str(msg.format).lower()
    if "compresseddepth" in fmt:
        raise ConvertError(f"compressed image format {msg.format!r} is a compressedDepth image, not colour")
    if fmt and not any(codec in fmt for codec in ("jpeg", "jpg", "png")):
        raise ConvertError(f"unsupported compressed image format {msg.format!r}: publish jpeg or png")
    buf = np.frombuffer(memoryview(msg.data), dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None or img.size == 0:
        raise ConvertError(f"cannot decode a CompressedImage ({msg.format!r}, {buf.size} bytes): corrupt data?")
    if img.dtype == np.uint16:
        img = np.right_shift(img, 8).astype(np.uint8)
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    # OpenCV decodes to BGR(A) regardless of the format string, unless the publisher stored RGB
    # data as "bgr8" (image_transport writes "<enc>; <codec> compressed bgr8"). Only a raw rgb
    # payload with no colour conversion ("rgb8; png compressed rgb8") needs no swap.
    if fmt.endswith("compressed rgb8"):
        return np.ascontiguousarray(img[..., :3])
    return np.ascontiguousarray(img[..., 2::-1])


@_expects("sensor_msgs/Image depth")
def depth_msg_to_m(msg: Any) -> np.ndarray:
    """Depth image (32FC1 metres or 16UC1 millimetres) -> ``(H, W) float32`` metres, NaN invalid.

    Per REP 118 non-finite 32FC1 values and 0 in 16UC1 mean "no measurement"; they, and any
    value <= 0, become NaN.
    """
    enc = str(msg.encoding)
    pix = image_array(msg)[..., 0]
    if enc == "32FC1":
        depth = pix.astype(np.float32, copy=True)
    elif enc in ("16UC1", "mono16"):
        depth = pix.astype(np.float32) * np.float32(1e-3)
    else:
        raise ConvertError(f"depth image encoding {enc!r} is not supported: use 32FC1 (m) or 16UC1 (mm)")
    depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    return depth


@_expects("sensor_msgs/CameraInfo")
def camera_info_K(msg: Any) -> np.ndarray:
    """sensor_msgs/CameraInfo -> intrinsics ``K (3, 3) float64`` (ROS 2 ``k`` or ROS 1 ``K``)."""
    k = getattr(msg, "k", None)
    if k is None:
        k = msg.K
    arr = np.asarray(k, dtype=np.float64).ravel()
    # NaN compares False with everything, so test "valid" positively: finite, 0 < fx, fy <= MAX_FOCAL_PX,
    # |cx|, |cy| <= MAX_FOCAL_PX, K[1, 0] = 0, last row [0 0 1] (a driver filling K with garbage must not
    # reach the network with it)
    valid = (arr.size == 9 and bool(np.isfinite(arr).all()) and 0 < arr[0] <= MAX_FOCAL_PX
             and 0 < arr[4] <= MAX_FOCAL_PX and abs(arr[2]) <= MAX_FOCAL_PX and abs(arr[5]) <= MAX_FOCAL_PX)
    if not valid or arr[3] != 0 or arr[6] != 0 or arr[7] != 0 or arr[8] != 1:
        raise ConvertError(
            f"CameraInfo K {arr.tolist()} is not a valid pinhole matrix [fx s cx; 0 fy cy; 0 0 1] (finite, "
            f"0 < fx, fy <= {MAX_FOCAL_PX:g} px): the camera is not calibrated; publish a calibrated camera_info "
            "(or pass a rig YAML / a bag with one)"
        )
    return arr.reshape(3, 3).copy()


@_expects("sensor_msgs/CameraInfo")
def camera_info_calibration(msg: Any) -> CameraCalibration:
    """sensor_msgs/CameraInfo -> :class:`~dynadepth_core.geometry.undistort.CameraCalibration`.

    K checked as :func:`camera_info_K`; the distortion model, D and P (ROS 2 ``d``/``p`` or ROS 1
    ``D``/``P``) as published; the estimator undistorts images of a calibration with non-zero D.
    """
    d = getattr(msg, "d", None)
    p = getattr(msg, "p", None)
    return calibration_from_arrays(
        camera_info_K(msg), int(msg.width), int(msg.height), str(msg.distortion_model),
        np.asarray(msg.D if d is None else d, dtype=np.float64),
        np.asarray(msg.P if p is None else p, dtype=np.float64),
    )


@_expects("sensor_msgs/CameraInfo")
def camera_info_size(msg: Any) -> tuple[int, int]:
    """``(height, width)`` of a sensor_msgs/CameraInfo."""
    return int(msg.height), int(msg.width)


@_expects("sensor_msgs/Imu")
def imu_msg_arrays(msg: Any, validate: bool = False) -> tuple[int, np.ndarray, np.ndarray]:
    """sensor_msgs/Imu -> ``(stamp_ns, gyro (3,) rad/s, accel (3,) m/s^2)`` in the IMU frame.

    ``validate``: raise :class:`ConvertError` for a NaN/inf value or one beyond any physical IMU's
    range (:data:`MAX_GYRO_RAD_S`, :data:`MAX_ACCEL_M_S2`); the node validates every sample, bag
    readers leave it to the estimator's intake, which counts non-finite samples.
    """
    w, a = msg.angular_velocity, msg.linear_acceleration
    g3, a3 = (float(w.x), float(w.y), float(w.z)), (float(a.x), float(a.y), float(a.z))
    if validate:
        # plain float checks: this runs at the IMU rate (1 kHz and more), numpy reductions cost 10x more
        if not all(math.isfinite(v) for v in g3 + a3):
            raise ConvertError(f"IMU sample has non-finite values (gyro={g3}, accel={a3}); sample dropped")
        if max(map(abs, g3)) > MAX_GYRO_RAD_S or max(map(abs, a3)) > MAX_ACCEL_M_S2:
            raise ConvertError(f"IMU sample out of physical range (gyro={g3} rad/s, accel={a3} m/s^2); sample dropped")
    return header_stamp_ns(msg, 0), np.array(g3, dtype=np.float64), np.array(a3, dtype=np.float64)


def _transform_matrix(translation: Any, rotation: Any) -> np.ndarray:
    q = np.array([rotation.x, rotation.y, rotation.z, rotation.w], dtype=np.float64)
    if not np.isfinite(q).all() or float(np.linalg.norm(q)) == 0.0:
        raise ConvertError("transform with a zero or non-finite quaternion: the bag's tf data is invalid")
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(q)
    m[:3, 3] = [translation.x, translation.y, translation.z]
    return m


@_expects("tf2_msgs/TFMessage")
def tf_static_to_transforms(msg: Any) -> list[tuple[str, str, np.ndarray]]:
    """tf2_msgs/TFMessage -> ``[(parent, child, T_parent_child (4, 4) float64), ...]``.

    ``T_parent_child`` maps child-frame points into the parent frame. Leading slashes of frame ids
    (ROS 1 style) are stripped.
    """
    out = []
    for tr in msg.transforms:
        parent = str(tr.header.frame_id).lstrip("/")
        child = str(tr.child_frame_id).lstrip("/")
        out.append((parent, child, _transform_matrix(tr.transform.translation, tr.transform.rotation)))
    return out


@_expects("nav_msgs/Odometry")
def odometry_msg_arrays(msg: Any) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """nav_msgs/Odometry -> ``(stamp_ns, T_parent_child (4, 4), v_lin (3,), v_ang (3,))``.

    The twist is in ``child_frame_id`` axes (nav_msgs/Odometry definition).
    """
    pose = msg.pose.pose
    t_pc = _transform_matrix(pose.position, pose.orientation)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    return (
        header_stamp_ns(msg, 0),
        t_pc,
        np.array([lin.x, lin.y, lin.z], dtype=np.float64),
        np.array([ang.x, ang.y, ang.z], dtype=np.float64),
    )


def gnss_velocity_msg_arrays(msg: Any) -> tuple[int, np.ndarray, np.ndarray]:
    """geometry_msgs/TwistWithCovarianceStamped (``/gnss/velocity``) -> ``(stamp_ns, v (3,), var (3,))``.

    ``v`` [m/s] in the message's (ENU) frame; ``var`` [(m/s)^2] the diagonal of the linear block of
    the covariance (NaN where the message says "unknown": 0 or negative).
    """
    lin = msg.twist.twist.linear
    cov = np.asarray(msg.twist.covariance, dtype=np.float64).reshape(6, 6)
    var = np.diag(cov)[:3].copy()
    var[~(var > 0)] = np.nan
    return header_stamp_ns(msg, 0), np.array([lin.x, lin.y, lin.z], dtype=np.float64), var
