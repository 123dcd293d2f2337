"""Hypothesis fuzzing of the message conversions and the estimator facade.

Random field values (sizes, steps, encodings, byte lengths, formats, NaN/inf/huge floats, stamps)
go into ``dynadepth_ros.conversions``, ``dynadepth_core.data.convert`` and
``Estimator.feed_imu/feed_image`` (a tiny random model). Only the documented clean error types
(:class:`DynaDepthError` subclasses) may escape; every output is finite or NaN-marked.
``max_examples`` is small to keep CI time (the seeds are derandomised: failures reproduce).
"""

from __future__ import annotations

import functools
from types import SimpleNamespace
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu

from dynadepth_core.data import convert as core_conv
from dynadepth_core.errors import DynaDepthError
from dynadepth_core.geometry.undistort import scaled_to_image
from dynadepth_ros import conversions as conv

FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
ENCODINGS = ["rgb8", "bgr8", "mono8", "rgba8", "bgra8", "mono16", "16UC1", "32FC1", "8UC3", "yuv422", "", "RGB8",
             "bayer_rggb8", "32FC3"]
floats_any = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def image_fields(draw: st.DrawFn) -> dict[str, Any]:
    width = draw(st.sampled_from([0, 1, 3, 16, 64, 10**6, 2**31 - 1]))
    height = draw(st.sampled_from([0, 1, 2, 8, 32, 10**6]))
    bpp = draw(st.sampled_from([1, 2, 3, 4]))
    step = draw(st.one_of(st.just(max(width, 0) * bpp), st.integers(0, 300), st.sampled_from([2**32 - 1])))
    n_bytes = draw(st.one_of(st.just(min(step * height, 200_000)), st.integers(0, 4096)))
    return {
        "width": width, "height": height, "step": step, "encoding": draw(st.sampled_from(ENCODINGS)),
        "is_bigendian": draw(st.sampled_from([0, 1])), "data": bytes(draw(st.integers(0, 255)) for _ in range(0))
        + bytes(n_bytes),
    }


def _clean(fn: Any, *args: Any) -> Any:
    """Call ``fn``; a DynaDepthError is a clean refusal (returns None), anything else escapes and fails."""
    try:
        return fn(*args)
    except DynaDepthError as err:
        assert str(err)  # a message that says something
        return None


@FUZZ
@given(image_fields())
def test_ros_image_conversion(fields: dict[str, Any]) -> None:
    msg = Image(width=fields["width"], height=fields["height"], step=fields["step"], encoding=fields["encoding"],
                is_bigendian=fields["is_bigendian"], data=fields["data"])
    rgb = _clean(core_conv.image_msg_to_rgb, msg)  # the one conversion layer, on an rclpy message
    if rgb is not None:
        assert rgb.shape == (msg.height, msg.width, 3) and rgb.dtype == np.uint8
    depth = _clean(core_conv.depth_msg_to_m, msg)
    if depth is not None:
        assert depth.shape == (msg.height, msg.width) and depth.dtype == np.float32
        assert not np.isinf(depth).any() or msg.encoding == "32FC1"


@FUZZ
@given(image_fields())
def test_core_image_conversion(fields: dict[str, Any]) -> None:
    msg = SimpleNamespace(**fields)
    rgb = _clean(core_conv.image_msg_to_rgb, msg)
    if rgb is not None:
        assert rgb.shape == (msg.height, msg.width, 3) and rgb.dtype == np.uint8
    depth = _clean(core_conv.depth_msg_to_m, msg)
    if depth is not None:
        assert depth.shape == (msg.height, msg.width)
        assert not np.isinf(depth).any() and not (depth <= 0).any()  # NaN marks invalid pixels


@functools.cache
def _jpeg_png() -> tuple[bytes, bytes]:
    rgb = np.random.default_rng(0).integers(0, 256, (8, 16, 3), dtype=np.uint8)
    return (bytes(conv.rgb_to_compressed(rgb, None, "jpeg").data), bytes(conv.rgb_to_compressed(rgb, None, "png").data))


@FUZZ
@given(st.sampled_from(["jpeg", "png", "JPEG", "rgb8; jpeg compressed bgr8", "16UC1; compressedDepth", "", "tiff"]),
       st.sampled_from([0, 1]), st.integers(0, 2000), st.binary(max_size=64), st.integers(0, 2000))
def test_compressed_conversion(fmt: str, kind: int, cut: int, junk: bytes, at: int) -> None:
    data = bytearray(_jpeg_png()[kind])
    data = data[: max(cut, 0)] if cut < len(data) else data
    pos = min(at, len(data))
    data[pos : pos + len(junk)] = junk
    for fn, msg in ((core_conv.compressed_to_rgb, CompressedImage(format=fmt, data=bytes(data))),
                    (core_conv.compressed_to_rgb, SimpleNamespace(format=fmt, data=bytes(data)))):
        rgb = _clean(fn, msg)
        if rgb is not None:
            assert rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8 and rgb.size > 0


def _k_strategy() -> st.SearchStrategy[list[float]]:
    plausible = st.lists(st.floats(1.0, 5000.0), min_size=9, max_size=9).map(
        lambda v: [v[0], 0.0, v[2], 0.0, v[4], v[5], 0.0, 0.0, 1.0])
    return st.one_of(st.lists(floats_any, min_size=9, max_size=9), plausible)


@FUZZ
@given(_k_strategy(), st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1))
def test_camera_info_conversion(k: list[float], width: int, height: int) -> None:
    info = _clean(core_conv.camera_info_calibration, CameraInfo(k=k, width=width, height=height))
    if info is not None:
        assert info.K.shape == (3, 3) and np.isfinite(info.K).all() and info.K[0, 0] > 0 and info.K[1, 1] > 0
    core = _clean(core_conv.camera_info_K, SimpleNamespace(k=k, width=width, height=height))
    if core is not None:
        assert np.isfinite(core).all() and core[0, 0] > 0 and core[1, 1] > 0
        np.testing.assert_array_equal(core[2], [0.0, 0.0, 1.0])


# fixed in c2ea2c8 (was: a last row other than [0 0 1] and fy=4.7e305 accepted, rescaling overflowed to inf)
@FUZZ
@given(_k_strategy(), st.integers(0, 4096), st.integers(0, 4096), st.integers(1, 4096), st.integers(1, 4096))
def test_ros_camera_info_rescaled_K_is_a_valid_intrinsic_matrix(
    k: list[float], width: int, height: int, img_w: int, img_h: int
) -> None:
    info = _clean(core_conv.camera_info_calibration, CameraInfo(k=k, width=width, height=height))
    if info is not None:
        K = scaled_to_image(info, (img_w, img_h)).K
        assert np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0
        np.testing.assert_array_equal(K[2], [0.0, 0.0, 1.0])


@FUZZ
@given(st.lists(floats_any, min_size=6, max_size=6), st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1))
def test_imu_conversion(values: list[float], sec: int, nanosec: int) -> None:
    msg = Imu()
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    (msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z,
     msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z) = values
    out = _clean(functools.partial(core_conv.imu_msg_arrays, validate=True), msg)
    if out is not None:
        assert np.isfinite(out[1]).all() and np.isfinite(out[2]).all() and isinstance(out[0], int)
    core = core_conv.imu_msg_arrays(SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
        angular_velocity=msg.angular_velocity, linear_acceleration=msg.linear_acceleration))
    assert core[0] == sec * 1_000_000_000 + nanosec  # the core converter copies, the estimator checks


@functools.cache
def _estimator() -> Any:
    from dynadepth_core.estimator import Estimator
    from dynadepth_core.estimator.config import RANDOM_CHECKPOINT, EstimatorConfig

    return Estimator(EstimatorConfig(checkpoint=RANDOM_CHECKPOINT, device="cpu", precision="fp32",
                                     input_size=(64, 64), random_preset="cpu", seed=1))


def _check_result(res: Any, shape: tuple[int, int]) -> None:
    assert res.depth.shape == shape
    assert not np.isinf(res.depth).any() and not (res.depth <= 0).any()  # finite > 0 or NaN
    for name in ("T_ck_ck1", "cov_ck_ck1", "T_odom_base", "cov_pose"):
        assert np.isfinite(getattr(res, name)).all(), name
    assert np.isfinite(res.twist).all()


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(-3, 12), floats_any, floats_any, st.booleans()), min_size=1, max_size=60),
       st.lists(st.tuples(st.integers(-60, 150), st.sampled_from([(32, 64), (1, 1), (17, 5), (48, 128)]),
                          st.sampled_from([None, 0.0, -1.0, float("nan"), float("inf"), 1e-9, 1e9])),
                min_size=1, max_size=4))
def test_estimator_facade(imu: list[tuple[int, float, float, bool]], images: list[tuple[int, Any, Any]]) -> None:
    est = _estimator()
    est.reset("fuzz", odometry=True)
    base = 10**12
    results = []
    t_ms = 0  # stamps are random walks: mostly increasing, with duplicates and steps back
    for dt_ms, g, a, nice in imu:
        t_ms += dt_ms
        gyro = np.array([0.01, g if not nice else 0.02, 0.0])
        accel = np.array([0.0, -9.81, a if not nice else 0.1])
        _clean(est.feed_imu, base + t_ms * 1_000_000, gyro, accel)
    t_ms = 0
    for dt_ms, (h, w), f in images:
        t_ms += dt_ms
        image = np.random.default_rng(t_ms & 0xFFFF).integers(0, 256, (h, w, 3), dtype=np.uint8)
        fx = 0.6 * w if f is None else f
        K = np.array([[fx, 0, w / 2], [0, fx, h / 2], [0, 0, 1.0]])
        out = _clean(est.feed_image, base + t_ms * 1_000_000, image, K)
        for res in out or []:
            results.append(res)
    for res in results + (_clean(est.flush) or []):
        _check_result(res, res.depth.shape)


def test_estimator_absurd_imu_keeps_outputs_finite() -> None:
    """1e300 rad/s straight into the estimator (replay/eval read bags without the node's check)."""
    est = _estimator()
    est.reset("absurd", odometry=True)
    K = np.array([[38.4, 0, 31.5], [0, 38.4, 15.5], [0, 0, 1.0]])
    image = np.random.default_rng(0).integers(0, 256, (32, 64, 3), dtype=np.uint8)
    t0, results = 2 * 10**12, []
    for k in range(4):
        for i in range(10):
            gyro = np.array([1e300 if k == 2 else 0.0, 0.0, 0.0])
            _clean(est.feed_imu, t0 + k * 100_000_000 + i * 10_000_000 - 50_000_000, gyro, np.array([0, -9.81, 0.0]))
        results += _clean(est.feed_image, t0 + k * 100_000_000, image, K) or []
    assert len(results) >= 3
    for res in results:
        _check_result(res, (32, 64))
