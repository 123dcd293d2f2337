"""Helpers of the in-process node reliability tests: build a DepthNode, craft and feed messages."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image, Imu
from std_msgs.msg import Header

from dynadepth_ros import conversions as conv
from tests.ros.capture import Captured
from tests.ros.node_factory import depth_node_factory

W, H = 64, 32
BASE = ["checkpoint:=random", "input_width:=64", "input_height:=64", "precision:=fp32", "publish.colored:=false"]
T0_NS = 100_000_000_000


@pytest.fixture
def make_node() -> Iterator[Any]:
    """Factory of in-process DepthNodes (own rclpy context each); warnings collected in ``node.warnings``."""
    with depth_node_factory(BASE) as make:  # no inference thread: the tests call work_once

        def factory(*params: str) -> Any:
            node = make(*params)
            node.warnings = []
            node.bad._warn = node.warnings.append
            node.depth_out = Captured(node.pub_depth)
            node.odom_out = Captured(node.pub_odom)
            return node

        yield factory


def K_of(width: int = W, height: int = H, f: float | None = None) -> np.ndarray:
    """Pinhole intrinsics with focal 0.6 width (or ``f``) and a centred principal point."""
    f = 0.6 * width if f is None else f
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def camera_info(width: int = W, height: int = H, f: float | None = None, frame_id: str = "cam") -> CameraInfo:
    """A CameraInfo for a ``width`` x ``height`` camera."""
    return conv.K_to_camera_info(K_of(width, height, f), width, height, Header(frame_id=frame_id))


def imu_msg(t_ns: int, gyro: tuple[float, float, float] = (0.0, 0.0, 0.0),
            accel: tuple[float, float, float] = (0.0, -9.81, 0.0), frame_id: str = "imu") -> Imu:
    """An Imu message (optical-like axes: gravity reaction along -y)."""
    msg = Imu()
    msg.header.stamp = conv.ns_to_stamp(t_ns)
    msg.header.frame_id = frame_id
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (float(v) for v in gyro)
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (float(v) for v in accel)
    return msg


def image_msg(t_ns: int, seed: int = 0, frame_id: str = "cam", width: int = W, height: int = H) -> Image:
    """A random bgr8 image."""
    rgb = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    return conv.rgb_to_image(rgb, Header(stamp=conv.ns_to_stamp(t_ns), frame_id=frame_id), "bgr8")


def feed_imu_span(node: Any, t_start_ns: int, t_end_ns: int, rate_hz: float = 200.0) -> int:
    """IMU samples at ``rate_hz`` covering [t_start, t_end]; returns how many were fed."""
    step = round(1e9 / rate_hz)
    last = getattr(node, "last_imu_fed_ns", None)
    if last is not None and last < t_end_ns and t_start_ns <= last:
        t_start_ns = last + step  # continue the stream: no duplicate stamps from overlapping spans
    n = 0
    for t in range(t_start_ns, t_end_ns + step, step):
        node._on_imu(imu_msg(t))
        node.last_imu_fed_ns = t
        n += 1
    node.imu_fed = getattr(node, "imu_fed", 0) + n
    return n


def good_frames(node: Any, k0: int, n: int, period_ns: int = 100_000_000, t0_ns: int = T0_NS,
                imu_rate_hz: float = 200.0, frame_id: str = "cam") -> int:
    """Feed ``n`` good frames (with IMU covering each) and process them; returns depth messages published."""
    before = len(node.depth_out.messages)
    for k in range(k0, k0 + n):
        t = t0_ns + k * period_ns
        feed_imu_span(node, t - period_ns, t + 20_000_000, imu_rate_hz)
        node._on_image(image_msg(t, seed=k, frame_id=frame_id))
        node._work()  # the inference callback as the executor runs it (never raises)
    node._work()
    return len(node.depth_out.messages) - before


def diag(node: Any) -> dict[str, str]:
    """The key values of the node's /diagnostics status right now."""
    node._estimator_stats = node._estimator.stats
    msg = node.stats.diagnostics(Header(), "depth", node._estimator.stats, dict(node.bad.counts))
    return {kv.key: kv.value for kv in msg.status[0].values}
