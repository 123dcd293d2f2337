"""depth_node in process under bad input: it keeps running, counts each kind, warns once, recovers.

Every test feeds a few good frames, then the bad input, then good frames again, and checks that
the node (a) never raised, (b) counted the bad input under its kind in /diagnostics, (c) warned
once per kind (rate limited) and (d) still publishes depth for the good frames afterwards.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from dynadepth_core.data.convert import depth_msg_to_m
from dynadepth_ros import conversions as conv
from tests.reliability.node_util import (
    T0_NS,
    H,
    W,
    camera_info,
    diag,
    feed_imu_span,
    good_frames,
    image_msg,
    imu_msg,
)


def _bad_images(t_ns: int) -> list[tuple[str, Image | CompressedImage]]:
    """(what, message) for every kind of broken image we try."""
    out: list[tuple[str, Image | CompressedImage]] = []
    m = image_msg(t_ns)
    m.encoding = "yuv422_yuy2_unknown"
    out.append(("unsupported encoding", m))
    m = image_msg(t_ns)
    m.step = 7  # less than width * 3
    out.append(("step too small", m))
    m = image_msg(t_ns)
    m.data = bytes(m.data[: len(m.data) // 2])
    out.append(("data shorter than height * step", m))
    m = image_msg(t_ns)
    m.width, m.height, m.step, m.data = 0, 0, 0, b""
    out.append(("zero-size image", m))
    m = image_msg(t_ns)
    m.height = H * 2  # header says taller than the data
    out.append(("height inconsistent with data", m))
    m = image_msg(t_ns)
    m.encoding = "32FC1"  # (16UC1/mono16 decode as 16-bit grey, as replay and training read them)
    out.append(("float depth encoding on the colour topic", m))
    return out


def _bad_compressed(t_ns: int) -> list[tuple[str, CompressedImage]]:
    header = Header(stamp=conv.ns_to_stamp(t_ns), frame_id="cam")
    rgb = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    good = conv.rgb_to_compressed(rgb, header, "jpeg")
    out = []
    c = CompressedImage(header=header, format="jpeg", data=bytes(good.data[: len(good.data) // 3]))
    out.append(("truncated jpeg", c))
    c = CompressedImage(header=header, format="png", data=b"\x89PNG\r\n\x1a\n" + bytes(200))
    out.append(("png with garbage after the magic", c))
    out.append(("empty data", CompressedImage(header=header, format="jpeg", data=b"")))
    out.append(("unknown format", CompressedImage(header=header, format="webp2000", data=bytes(good.data))))
    return out


def test_broken_images_are_counted_warned_once_and_the_node_recovers(make_node: Any) -> None:
    node = make_node()
    node._on_camera_info(camera_info())
    assert good_frames(node, 0, 2) == 2
    bad = _bad_images(T0_NS + 250_000_000)
    for _, msg in bad:
        node._on_image(msg)
        node._work()
    counts = diag(node)
    assert counts["bad_image"] == str(len(bad)), counts
    assert "bad_internal" not in counts, node.warnings
    image_warnings = [w for w in node.warnings if w.startswith("[image]")]
    assert len(image_warnings) == 1, node.warnings  # rate limited: one per kind per 10 s
    assert good_frames(node, 3, 3) == 3  # recovers: depth for every good frame afterwards
    depth = depth_msg_to_m(node.depth_out.messages[-1])
    assert depth.shape == (H, W) and np.isfinite(depth).all()


def test_broken_compressed_images_are_counted_and_the_node_recovers(make_node: Any) -> None:
    node = make_node("compressed:=true")
    node._on_camera_info(camera_info())
    bad = _bad_compressed(T0_NS)
    for _, msg in bad:
        node._on_image(msg)
        node._work()
    header = Header(stamp=conv.ns_to_stamp(T0_NS + 100_000_000), frame_id="cam")
    feed_imu_span(node, T0_NS - 50_000_000, T0_NS + 300_000_000)
    for k in (1, 2):
        header = Header(stamp=conv.ns_to_stamp(T0_NS + k * 100_000_000), frame_id="cam")
        rgb = np.random.default_rng(k).integers(0, 256, (H, W, 3), dtype=np.uint8)
        node._on_image(conv.rgb_to_compressed(rgb, header, "png"))
        node._work()
    node._work()
    counts = diag(node)
    assert counts["bad_image"] == str(len(bad)) and "bad_internal" not in counts, counts
    assert len([w for w in node.warnings if w.startswith("[image]")]) == 1
    assert len(node.depth_out.messages) == 2


def test_camera_info_missing_then_zero_focal_then_valid(make_node: Any) -> None:
    node = make_node()
    assert good_frames(node, 0, 2) == 0  # no CameraInfo yet: skipped and counted
    assert diag(node)["frames_without_camera_info"] == "2"
    for f in (0.0, -5.0, float("nan"), float("inf")):
        node._on_camera_info(camera_info(f=f))
    counts = diag(node)
    assert counts["bad_camera_info"] == "4", counts  # zero, negative, NaN, inf focal length
    assert good_frames(node, 2, 2) == 0  # still no valid calibration: nothing published
    info = camera_info()
    info.width = info.height = 0  # documented: an unset calibration size means "the image's size"
    node._on_camera_info(info)
    assert good_frames(node, 4, 3) == 3
    np.testing.assert_allclose(np.asarray(info.k), np.asarray(node._camera_info.K).ravel())
    assert len([w for w in node.warnings if w.startswith("[camera_info]")]) == 1
    assert len([w for w in node.warnings if w.startswith("[no_camera_info]")]) == 1


@pytest.mark.parametrize(
    "value",
    [
        math.nan,
        math.inf,
        -math.inf,
        1e300,  # physically impossible: refused since c2ea2c8 (was: LinAlgError in odometry.step)
    ],
)
def test_imu_with_non_finite_or_absurd_values(make_node: Any, value: float) -> None:
    node = make_node()
    node._on_camera_info(camera_info())
    assert good_frames(node, 0, 2) == 2
    t = T0_NS + 150_000_000
    for i in range(20):
        node._on_imu(imu_msg(t + i * 5_000_000, gyro=(value, 0.0, 0.0)))
        node._on_imu(imu_msg(t + i * 5_000_000 + 1, accel=(0.0, value, 0.0)))
    node.last_imu_fed_ns = t + 19 * 5_000_000 + 1
    counts = diag(node)
    rejected = int(counts.get("bad_imu", "0")) + int(counts["estimator_imu_rejected"])
    assert rejected == 40, counts
    assert len([w for w in node.warnings if w.startswith("[imu]")]) == 1
    assert good_frames(node, 3, 3) == 3
    counts = diag(node)
    assert "bad_internal" not in counts, node.warnings
    last = node.odom_out.messages[-1].pose.pose.position
    assert all(math.isfinite(v) for v in (last.x, last.y, last.z))


def test_duplicate_and_out_of_order_stamps(make_node: Any) -> None:
    node = make_node()
    node._on_camera_info(camera_info())
    assert good_frames(node, 0, 3) == 3
    t_last = T0_NS + 2 * 100_000_000
    for _ in range(3):  # duplicate IMU stamps and one slightly out of order (inside backwards_jump_s)
        node._on_imu(imu_msg(t_last + 20_000_000))
    node._on_imu(imu_msg(t_last - 30_000_000))
    stats = node._estimator.stats
    assert stats.imu_rejected >= 3, stats
    published = len(node.depth_out.messages)
    for stamp in (t_last, t_last - 50_000_000):  # duplicate frame stamp, then one slightly older
        node._on_image(image_msg(stamp))
        node._work()
    assert node._estimator.stats.frames_dropped >= 2 or len(node.depth_out.messages) == published
    assert "bad_internal" not in diag(node)
    assert good_frames(node, 3, 3) == 3
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in node.depth_out.messages]
    assert len(stamps) == len(set(stamps)) and stamps == sorted(stamps)  # never a duplicate / reordered output


def test_imu_gap_is_counted_and_frames_still_publish(make_node: Any) -> None:
    node = make_node()
    node._on_camera_info(camera_info())
    assert good_frames(node, 0, 2) == 2
    # 300 ms without IMU (> max_imu_gap_s = 50 ms), frames keep coming
    for k in (2, 3, 4):
        node._on_image(image_msg(T0_NS + k * 100_000_000, seed=k))
        node._work()
    feed_imu_span(node, T0_NS + 400_000_000, T0_NS + 520_000_000)
    node._work()
    counts = diag(node)
    assert int(counts["imu_gaps"]) >= 1, counts
    assert good_frames(node, 5, 3) == 3
    assert len(node.depth_out.messages) >= 2 + 3 + 1  # most frames of the gap published (vision-only)
    assert "bad_internal" not in diag(node)


@pytest.mark.parametrize("jump_s", [-30.0, -1.0, 5.0, 3600.0])
def test_clock_jumps_reset_the_filter_and_publishing_goes_on(make_node: Any, jump_s: float) -> None:
    node = make_node()
    node._on_camera_info(camera_info())
    assert good_frames(node, 0, 3) == 3
    t1 = T0_NS + 300_000_000 + int(jump_s * 1e9)
    assert good_frames(node, 0, 4, t0_ns=t1) >= 3
    counts = diag(node)
    assert counts["filter_resets"] == "1", counts
    assert "bad_internal" not in counts
    odom = node.odom_out.messages[-1].pose.pose.position
    assert all(math.isfinite(v) for v in (odom.x, odom.y, odom.z))
    stamps = [conv.stamp_to_ns(m.header.stamp) for m in node.depth_out.messages[-3:]]
    assert stamps == [t1 + k * 100_000_000 for k in (1, 2, 3)]


def test_camera_60hz_and_imu_2khz_every_frame_is_published(make_node: Any) -> None:
    # vg_init nets: fused from the first pair (the default alignment waits ~1 s = 60 frames here)
    node = make_node("estimator.vg_init:=nets")
    node._on_camera_info(camera_info())
    period = round(1e9 / 60)
    n = good_frames(node, 0, 12, period_ns=period, imu_rate_hz=2000.0)
    assert n == 12
    counts = diag(node)
    assert counts["estimator_imu_rejected"] == "0" and counts["estimator_imu_overflow"] == "0", counts
    assert int(counts["frames_vision_only"]) <= 1  # every pair fused with the 2 kHz IMU (maybe not the first)
    assert int(counts["imu_received"]) == node.imu_fed > 400  # every sample reached the estimator


def test_wrong_frame_ids_do_not_stop_the_node(make_node: Any) -> None:
    node = make_node()
    node._on_camera_info(camera_info(frame_id="some_other_camera"))
    n = good_frames(node, 0, 3, frame_id="")
    n += good_frames(node, 3, 2, frame_id="left_camera_optical")
    assert n == 5
    # the depth keeps the image's own frame id (pixel aligned), whatever CameraInfo said
    assert [m.header.frame_id for m in node.depth_out.messages] == [""] * 3 + ["left_camera_optical"] * 2
    assert "bad_internal" not in diag(node)
