"""convert.py: every image encoding (with row padding and byte order), compressed, depth, K, IMU, tf."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from dynadepth_core.data.bag_writer import (
    camera_info_msg,
    compressed_image_msg,
    depth_msg,
    image_msg,
    imu_msg,
    odometry_msg,
    tf_static_msg,
    typestore_for,
)
from dynadepth_core.data.convert import (
    camera_info_K,
    compressed_to_rgb,
    depth_msg_to_m,
    image_msg_to_rgb,
    imu_msg_arrays,
    odometry_msg_arrays,
    tf_static_to_transforms,
)
from dynadepth_core.data.errors import ConvertError

TS = typestore_for("humble")
RNG = np.random.default_rng(3)
RGB = RNG.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)


def _raw_image(pix: np.ndarray, encoding: str, pad: int = 0, big_endian: bool = False) -> Any:
    """An Image whose rows carry ``pad`` junk bytes after the pixels (step > width * bpp)."""
    h, w = pix.shape[:2]
    data = pix.astype(pix.dtype.newbyteorder(">" if big_endian else "<")).reshape(h, -1).view(np.uint8)
    rows = np.concatenate([data, np.full((h, pad), 0xAB, np.uint8)], axis=1)
    hdr = TS.types["std_msgs/msg/Header"](stamp=TS.types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="c")
    return TS.types["sensor_msgs/msg/Image"](
        header=hdr, height=h, width=w, encoding=encoding, is_bigendian=int(big_endian), step=rows.shape[1],
        data=rows.reshape(-1),
    )


@pytest.mark.parametrize("pad", [0, 3])
def test_colour_encodings(pad: int) -> None:
    alpha = RNG.integers(0, 256, size=(5, 7, 1), dtype=np.uint8)
    cases = {
        "rgb8": RGB,
        "bgr8": RGB[..., ::-1],
        "rgba8": np.concatenate([RGB, alpha], -1),
        "bgra8": np.concatenate([RGB[..., ::-1], alpha], -1),
    }
    for enc, pix in cases.items():
        out = image_msg_to_rgb(_raw_image(np.ascontiguousarray(pix), enc, pad))
        assert out.dtype == np.uint8 and out.shape == (5, 7, 3)
        assert np.array_equal(out, RGB), enc


@pytest.mark.parametrize("big_endian", [False, True])
def test_mono_and_16bit(big_endian: bool) -> None:
    mono = RGB[..., 0]
    out = image_msg_to_rgb(_raw_image(mono[..., None], "mono8", pad=1))
    assert np.array_equal(out, np.repeat(mono[..., None], 3, -1))
    mono16 = (mono.astype(np.uint16) << 8) | 0x7F
    out16 = image_msg_to_rgb(_raw_image(mono16[..., None], "16UC1", pad=2, big_endian=big_endian))
    assert np.array_equal(out16[..., 1], mono)


def test_builder_round_trip_and_errors() -> None:
    assert np.array_equal(image_msg_to_rgb(image_msg(0, "c", RGB)), RGB)
    bad = _raw_image(RGB, "rgb8")
    bad.step = 10  # < 7 * 3
    with pytest.raises(ConvertError, match="step 10"):
        image_msg_to_rgb(bad)
    with pytest.raises(ConvertError, match="encoding 'yuv422' is not supported"):
        image_msg_to_rgb(_raw_image(RGB, "yuv422"))
    with pytest.raises(ConvertError, match="use depth_msg_to_m"):
        image_msg_to_rgb(depth_msg(0, "c", np.ones((2, 2), np.float32)))


def test_compressed_png_exact_and_jpeg_close() -> None:
    assert np.array_equal(compressed_to_rgb(compressed_image_msg(0, "c", RGB, fmt="png")), RGB)
    smooth = np.tile(np.linspace(0, 255, 16, dtype=np.uint8)[None, :, None], (16, 1, 3))
    smooth[..., 1] = 200  # distinct channels catch an RGB/BGR swap
    jpg = compressed_to_rgb(compressed_image_msg(0, "c", smooth, fmt="jpeg"))
    assert np.abs(jpg.astype(int) - smooth).mean() < 4
    broken = compressed_image_msg(0, "c", RGB, fmt="png")
    broken.data = broken.data[:20]
    with pytest.raises(ConvertError, match="cannot decode a CompressedImage"):
        compressed_to_rgb(broken)


def test_depth_32f_and_16u() -> None:
    d = np.array([[1.5, np.nan], [np.inf, 0.0]], dtype=np.float32)
    out = depth_msg_to_m(depth_msg(0, "c", d))
    assert out[0, 0] == np.float32(1.5) and np.isnan(out[0, 1]) and np.isnan(out[1, 0]) and np.isnan(out[1, 1])
    mm = np.array([[1500, 0], [65535, 7]], dtype=np.uint16)
    out16 = depth_msg_to_m(_raw_image(mm[..., None], "16UC1", pad=2, big_endian=True))
    assert out16[0, 0] == pytest.approx(1.5) and np.isnan(out16[0, 1]) and out16[1, 1] == pytest.approx(0.007)
    assert out16[1, 0] == pytest.approx(65.535)


def test_camera_info_imu_odometry_tf() -> None:
    K = np.array([[100.0, 0, 31.5], [0, 101.0, 15.5], [0, 0, 1]])
    info = camera_info_msg(0, "c", K, 64, 32)
    assert np.array_equal(camera_info_K(info), K) and info.distortion_model == "plumb_bob"
    assert np.array_equal(np.asarray(info.p).reshape(3, 4)[:, :3], K)
    stamp, gyro, accel = imu_msg_arrays(imu_msg(3_000_000_001, "imu", [1, 2, 3], [4, 5, 6]))
    assert stamp == 3_000_000_001 and gyro.tolist() == [1, 2, 3] and accel.tolist() == [4, 5, 6]
    q = np.array([0.0, 0.0, np.sin(0.25), np.cos(0.25)])  # 0.5 rad yaw
    s, t_pc, v, w = odometry_msg_arrays(odometry_msg(7, "odom", "base_link", [1, 2, 3], q, [4, 0, 0], [0, 0, 0.5]))
    assert s == 7 and t_pc[0, 0] == pytest.approx(np.cos(0.5)) and t_pc[1, 0] == pytest.approx(np.sin(0.5))
    assert t_pc[:3, 3].tolist() == [1, 2, 3] and v[0] == 4 and w[2] == 0.5
    t_bc = np.eye(4)
    t_bc[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    t_bc[:3, 3] = [0.8, 0.0, 1.65]
    (parent, child, back), = tf_static_to_transforms(tf_static_msg([(0, "/base_link", "camera", t_bc)]))
    assert (parent, child) == ("base_link", "camera")
    assert np.allclose(back, t_bc, atol=1e-12)
