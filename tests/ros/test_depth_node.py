"""depth_node in process (no DDS round trip): inputs, optional outputs, resolutions and diagnostics."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import Image, Imu, PointCloud2
from std_msgs.msg import Header

from dynadepth_core.data.convert import depth_msg_to_m
from dynadepth_core.evaluation.velodyne import pointcloud2_xyz
from dynadepth_ros import conversions as conv
from tests.ros.capture import Captured
from tests.ros.node_factory import depth_node_factory

W, H = 128, 64
BASE = ["checkpoint:=random", "input_width:=128", "input_height:=64", "precision:=fp32"]


@pytest.fixture
def make_node() -> Iterator[Any]:
    with depth_node_factory(BASE) as factory:  # default: no inference thread, the tests call work_once
        yield factory


def _K(width: int = W, height: int = H) -> np.ndarray:
    return np.array([[0.6 * width, 0, (width - 1) / 2], [0, 0.6 * width, (height - 1) / 2], [0, 0, 1.0]])


def _imu(node: Any, t_ns: int) -> None:
    for i in range(11):
        msg = Imu()
        msg.header.stamp = conv.ns_to_stamp(t_ns - 50_000_000 + i * 10_000_000)
        msg.linear_acceleration.y = -9.81
        node._on_imu(msg)


def _frames(node: Any, n: int, compressed: str | None = None, with_imu: bool = True, k0: int = 0) -> list[Any]:
    rng = np.random.default_rng(1)
    results = []
    for k in range(k0, k0 + n):
        t_ns = 2_000_000_000 + k * 100_000_000
        if with_imu:
            _imu(node, t_ns)
        rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        header = Header(stamp=conv.ns_to_stamp(t_ns), frame_id="cam_optical")
        msg = conv.rgb_to_compressed(rgb, header, compressed) if compressed else conv.rgb_to_image(rgb, header, "bgr8")
        node._on_image(msg)
        results += node.work_once()
    return results


def test_depth_keeps_header_and_resolution_and_odometry_frames(make_node: Any) -> None:
    node = make_node()
    node._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header(frame_id="cam_optical")))
    depth, info, odom, ego = (Captured(p) for p in (node.pub_depth, node.pub_depth_info, node.pub_odom, node.pub_ego))
    _frames(node, 3)
    assert len(depth.messages) == 3 and len(odom.messages) == 3
    assert len(ego.messages) == 2  # no relative motion for the first frame
    msg: Image = depth.messages[-1]
    assert (msg.encoding, msg.width, msg.height, msg.header.frame_id) == ("32FC1", W, H, "cam_optical")
    assert conv.stamp_to_ns(msg.header.stamp) == 2_200_000_000
    arr = depth_msg_to_m(msg)
    assert np.isfinite(arr).all() and arr.min() > 0
    np.testing.assert_allclose(np.asarray(info.messages[-1].k).reshape(3, 3), _K())
    assert (odom.messages[-1].header.frame_id, odom.messages[-1].child_frame_id) == ("odom", "base_link")
    assert ego.messages[-1].header.frame_id == "cam_optical"


def test_compressed_input_and_calibration_at_another_size(make_node: Any) -> None:
    node = make_node("compressed:=true", "output_resolution:=model", "input_width:=96")
    # calibrated at twice the image size: K must be halved for the image
    node._on_camera_info(conv.K_to_camera_info(_K(2 * W, 2 * H), 2 * W, 2 * H, Header()))
    depth, info = Captured(node.pub_depth), Captured(node.pub_depth_info)
    results = _frames(node, 2, compressed="png")
    assert len(results) == 2 and len(depth.messages) == 2
    assert (depth.messages[-1].width, depth.messages[-1].height) == (96, 64)  # the network's resolution
    K_out = np.asarray(info.messages[-1].k).reshape(3, 3)
    assert K_out[0, 0] == pytest.approx(_K()[0, 0] * 96 / W) and K_out[1, 1] == pytest.approx(_K()[1, 1])


def _wait_subscribed(pub: Any, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert pub.get_subscription_count() > 0


def test_preview_and_points_only_while_subscribed(make_node: Any) -> None:
    node = make_node("publish.points:=true", "publish.points_stride:=4")
    node._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header()))
    colored, points = Captured(node.pub_colored), Captured(node.pub_points)
    _frames(node, 1)
    assert colored.messages == [] and points.messages == []  # nobody listens: nothing computed
    listener = rclpy.create_node("listener", context=node.context)
    listener.create_subscription(Image, "/depth_node/depth/colored", lambda m: None, 10)
    listener.create_subscription(PointCloud2, "/depth_node/points", lambda m: None, 10)
    try:
        _wait_subscribed(node.pub_colored)
        _wait_subscribed(node.pub_points)
        _frames(node, 1, k0=1)
    finally:
        listener.destroy_node()
    assert len(colored.messages) == 1 and colored.messages[0].encoding == "rgb8"
    cloud = points.messages[0]
    assert cloud.width == (H // 4) * (W // 4)  # every valid pixel of the stride grid
    assert pointcloud2_xyz(cloud)[:, 2].min() > 0


def _status(node: Any) -> DiagnosticStatus:
    msg = node.stats.diagnostics(Header(), "depth", node._estimator.stats, dict(node.bad.counts))
    return msg.status[0]


def test_diagnostics_report_fusion_then_vision_only(make_node: Any) -> None:
    node = make_node("estimator.vg_init:=nets")  # fused from the first pair (alignment waits ~1 s of frames)
    node._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header()))
    _frames(node, 3)
    node._estimator_stats = node._estimator.stats
    values = {kv.key: kv.value for kv in _status(node).values}
    assert values["frames_published"] == "3" and values["vision_only"] == "false"
    assert values["imu_received"] == "33" and values["filter_health"] == "ok"
    assert _status(node).level == DiagnosticStatus.OK
    fresh = make_node()
    fresh._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header()))
    _frames(fresh, 3, with_imu=False)
    status = _status(fresh)
    values = {kv.key: kv.value for kv in status.values}
    assert values["vision_only"] == "true" and status.level == DiagnosticStatus.WARN
    assert "vision-only" in status.message


def test_bad_gnss_messages_are_counted_and_the_node_keeps_running(make_node: Any) -> None:
    from geometry_msgs.msg import TwistWithCovarianceStamped

    node = make_node("estimator.vg_init:=nets")
    node._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header()))
    bad = TwistWithCovarianceStamped()
    bad.header.stamp = conv.ns_to_stamp(2_000_000_000)
    bad.twist.twist.linear.x = float("nan")
    node._on_gnss(bad)
    good = TwistWithCovarianceStamped()
    good.header.stamp = conv.ns_to_stamp(2_050_000_000)
    good.twist.twist.linear.x = 1.5
    node._on_gnss(good)
    node._on_gnss(good)  # the same stamp again: out of order, dropped
    results = _frames(node, 3)
    assert len(results) == 3
    stats = node._estimator.stats
    assert stats.gnss_in == 3 and stats.gnss_rejected == 2


def test_image_before_camera_info_is_skipped_and_counted(make_node: Any) -> None:
    node = make_node()
    assert _frames(node, 2) == []
    assert node.stats.no_camera_info == 2 and node.bad.counts["no_camera_info"] == 2
    node._on_camera_info(conv.K_to_camera_info(np.zeros((3, 3)), W, H, Header()))  # zero focal length
    assert node.bad.counts["camera_info"] == 1
    node._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header()))
    assert len(_frames(node, 1, k0=2)) == 1


def test_an_exception_inside_a_callback_is_counted_not_raised(make_node: Any) -> None:
    node = make_node()
    node._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header()))

    def broken(*_args: Any) -> None:
        raise RuntimeError("simulated inference failure")

    real_poll, real_feed = node._estimator.poll, node._estimator.feed_imu
    node._estimator.poll, node._estimator.feed_imu = broken, broken
    node._on_image(conv.rgb_to_image(np.zeros((H, W, 3), np.uint8), Header(stamp=conv.ns_to_stamp(5))))
    node._work()  # the executor's entry point: must not raise
    node._on_imu(Imu())
    assert node.bad.counts["internal"] == 2
    node._estimator.poll, node._estimator.feed_imu = real_poll, real_feed
    assert len(_frames(node, 1, k0=3)) >= 1  # recovers


def _image_at(k: int) -> Image:
    rgb = np.random.default_rng(k).integers(0, 256, (H, W, 3), dtype=np.uint8)
    return conv.rgb_to_image(rgb, Header(stamp=conv.ns_to_stamp(2_000_000_000 + k * 100_000_000), frame_id="c"))


def test_stale_frames_are_dropped_keeping_the_newest(make_node: Any) -> None:
    node = make_node()  # frame_queue 1 (default)
    node._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header()))
    _imu(node, 2_300_000_000)
    for k in range(3):  # three frames arrive while inference is busy
        node._on_image(_image_at(k))
    results = node.work_once()
    assert [r.stamp_ns for r in results] == [2_200_000_000]  # only the newest ran
    assert node.stats.frames_dropped_stale == 2


def test_a_frame_queue_processes_bursts_in_order(make_node: Any) -> None:
    node = make_node("frame_queue:=2")
    node._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header()))
    for k in range(4):
        _imu(node, 2_000_000_000 + k * 100_000_000)
    for k in range(3):
        node._on_image(_image_at(k))
    results = node.work_once()
    assert [r.stamp_ns for r in results] == [2_100_000_000, 2_200_000_000]  # bounded: the oldest dropped
    assert node.stats.frames_dropped_stale == 1


def test_imu_callbacks_run_while_inference_is_busy(make_node: Any) -> None:
    """IMU is taken while the inference thread is blocked in the estimator (as main() spins the node)."""
    import threading

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    node = make_node(inference_thread=True)
    started, release = threading.Event(), threading.Event()

    def blocked_poll(*_args: Any) -> list[Any]:
        started.set()
        release.wait(timeout=60)
        return []

    node._estimator.poll = blocked_poll
    sender = rclpy.create_node("sender", context=node.context)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pub_imu = sender.create_publisher(Imu, "/imu", qos)
    pub_img = sender.create_publisher(Image, "/image", qos)
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        _wait_subscribed(pub_img)
        _wait_subscribed(pub_imu)
        pub_img.publish(_image_at(0))
        assert started.wait(timeout=30), "the inference thread never ran"
        for i in range(20):
            msg = Imu()
            msg.header.stamp = conv.ns_to_stamp(1_000_000_000 + i * 10_000_000)
            pub_imu.publish(msg)
        deadline = time.monotonic() + 30
        while node.stats.imu.total < 20 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not release.is_set()  # inference is still blocked ...
        assert node.stats.imu.total == 20  # ... and every IMU message was taken meanwhile
    finally:
        release.set()
        executor.shutdown()
        spinner.join(timeout=10)
        sender.destroy_node()


def test_a_burst_of_imu_is_taken_completely_and_in_order(make_node: Any) -> None:
    """The IMU callback drains the subscription queue: 3000 queued samples, none lost or reordered."""
    import threading

    from rclpy.executors import MultiThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    n = 3000
    node = make_node("qos.imu.reliability:=reliable", "qos.imu.depth:=5000", "estimator.imu_buffer_len:=5000")
    sender = rclpy.create_node("imu_sender", context=node.context)
    pub = sender.create_publisher(Imu, "/imu", QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    executor = MultiThreadedExecutor(num_threads=4, context=node.context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        _wait_subscribed(pub)
        for i in range(n):
            msg = Imu()
            msg.header.stamp = conv.ns_to_stamp(1_000_000_000 + i * 1_000_000)
            msg.linear_acceleration.z = 9.81
            pub.publish(msg)
        deadline = time.monotonic() + 60
        while node.stats.imu.total < n and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        executor.shutdown()
        spinner.join(timeout=10)
        sender.destroy_node()
    stats = node._estimator.stats
    assert node.stats.imu.total == n
    assert stats.imu_in == n and stats.imu_rejected == 0  # in order: no duplicate / out-of-order sample


def test_the_inference_thread_processes_frames_by_itself_and_stops_with_the_node(make_node: Any) -> None:
    import torch

    node = make_node("threads:=1", inference_thread=True)
    assert torch.get_num_threads() == 1
    assert node._worker is not None and node._worker.is_alive()
    depth = Captured(node.pub_depth)
    node._on_camera_info(conv.K_to_camera_info(_K(), W, H, Header()))
    for k in range(3):
        _imu(node, 2_000_000_000 + k * 100_000_000)
        node._on_image(_image_at(k))  # no work_once here: the thread is woken and runs the frame
        deadline = time.monotonic() + 30
        while len(depth.messages) < k + 1 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert len(depth.messages) == 3
    worker = node._worker
    node.destroy_node()
    assert not worker.is_alive()
    node.destroy_node()  # the fixture's second call is harmless
