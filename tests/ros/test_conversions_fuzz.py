"""Fuzz the one conversion layer with random rclpy field values: only its error may escape (issue #10)."""

from __future__ import annotations

import array

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu

from dynadepth_core.data import convert as core
from dynadepth_core.data.errors import ConvertError as ConversionError
from dynadepth_core.geometry.undistort import calibration_from_arrays, scaled_to_image

ENCODINGS = st.sampled_from([*core.SUPPORTED_ENCODINGS, "yuv422", "", "bayer_rggb8"])
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(
    height=st.integers(0, 12), width=st.integers(0, 12), step=st.integers(0, 64), encoding=ENCODINGS,
    big=st.booleans(), size=st.integers(0, 600),
)
def test_image_fields(height: int, width: int, step: int, encoding: str, big: bool, size: int) -> None:
    msg = Image(height=height, width=width, step=step, encoding=encoding, is_bigendian=int(big))
    msg.data = array.array("B", bytes(range(256)) * 3)[:size]
    for fn in (core.image_msg_to_rgb, core.depth_msg_to_m):
        try:
            out = fn(msg)
        except ConversionError:
            continue
        assert out.shape[:2] == (height, width)
        if fn is core.image_msg_to_rgb:
            assert out.shape[2] == 3 and out.dtype == np.uint8


@settings(max_examples=100, deadline=None)
@given(data=st.binary(max_size=200), fmt=st.sampled_from(["jpeg", "png", "rgb8; jpeg compressed bgr8", "tiff", ""]))
def test_compressed_fields(data: bytes, fmt: str) -> None:
    msg = CompressedImage(format=fmt)
    msg.data = array.array("B", data)
    try:
        out = core.compressed_to_rgb(msg)
    except ConversionError:
        return
    assert out.ndim == 3 and out.shape[2] == 3


@settings(max_examples=200, deadline=None)
@given(k=st.lists(FLOATS, min_size=9, max_size=9), w=st.integers(0, 4000), h=st.integers(0, 4000))
def test_camera_info_fields(k: list[float], w: int, h: int) -> None:
    msg = CameraInfo(width=w, height=h)
    msg.k = np.asarray(k)
    try:
        K = core.camera_info_K(msg)
    except ConversionError:
        return
    assert np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0
    scaled = scaled_to_image(calibration_from_arrays(K, w, h), (640, 480)).K
    assert np.isfinite(scaled).all() and scaled[0, 0] > 0 and scaled[2].tolist() == [0.0, 0.0, 1.0]


@settings(max_examples=200, deadline=None)
@given(values=st.lists(FLOATS, min_size=6, max_size=6), sec=st.integers(0, 2**31 - 1),
       nanosec=st.integers(0, 999_999_999))
def test_imu_fields(values: list[float], sec: int, nanosec: int) -> None:
    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    (msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z,
     msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z) = values
    try:
        stamp, gyro, accel = core.imu_msg_arrays(msg, validate=True)
    except ConversionError:
        assert not np.isfinite(values).all() or np.abs(values).max() > 1e3
        return
    assert stamp == sec * 1_000_000_000 + nanosec
    assert np.isfinite(gyro).all() and np.isfinite(accel).all()
