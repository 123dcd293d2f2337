"""A generated bag reads back with the expected topics, types, counts and stamps (both storages)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from dynadepth_core.data.synthetic.drive import write_bag
from dynadepth_core.data.synthetic.errors import SynthError
from tests.core.data.synthetic.conftest import small_drive


def _read(path: Path) -> tuple[dict[str, tuple[str, int]], dict[str, list[tuple[int, object]]]]:
    with AnyReader([path]) as reader:
        info = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        msgs: dict[str, list[tuple[int, object]]] = {}
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp if hasattr(msg, "header") else msg.transforms[0].header.stamp
            assert t_ns == stamp.sec * 1_000_000_000 + stamp.nanosec  # bag time = header stamp
            msgs.setdefault(conn.topic, []).append((t_ns, msg))
    return info, msgs


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_topics_counts_and_stamps(tmp_path: Path, storage: str) -> None:
    drive = small_drive(frames=4, noise_free_imu=False)
    out = tmp_path / f"drive_{storage}"
    counts = write_bag(drive, out, storage=storage, progress=False)
    info, msgs = _read(out)
    imu = drive.imu()
    frame_stamps, _ = drive.frame_times()
    assert info == {
        "/camera/image_raw": ("sensor_msgs/msg/Image", 4),
        "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", 4),
        "/ground_truth/depth": ("sensor_msgs/msg/Image", 4),
        "/ground_truth/odom": ("nav_msgs/msg/Odometry", 4),
        "/imu/data": ("sensor_msgs/msg/Imu", len(imu.stamps_ns)),
        "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
        "/gnss/velocity": ("geometry_msgs/msg/TwistWithCovarianceStamped", len(drive.gnss()[0])),
    }
    assert counts["/imu/data"] == len(imu.stamps_ns) == 71  # 0.3 s + 2 x 0.2 s margins at 100 Hz, both ends included
    for topic in ("/camera/image_raw", "/camera/camera_info", "/ground_truth/depth", "/ground_truth/odom"):
        assert [t for t, _ in msgs[topic]] == frame_stamps.tolist()
    imu_t = np.array([t for t, _ in msgs["/imu/data"]])
    assert np.all(np.diff(imu_t) == 10_000_000)
    assert imu_t[0] == frame_stamps[0] - 200_000_000 and imu_t[-1] == frame_stamps[-1] + 200_000_000
    img = msgs["/camera/image_raw"][0][1]
    assert (img.encoding, img.width, img.height, img.step) == ("rgb8", 160, 48, 480)
    dep = msgs["/ground_truth/depth"][0][1]
    assert dep.encoding == "32FC1"
    depth = np.frombuffer(bytes(dep.data), dtype="<f4").reshape(48, 160)
    assert np.isnan(depth[0]).any() and np.nanmin(depth) > 1.0  # sky at the top, nothing inside the car
    m = msgs["/imu/data"][0][1]
    assert m.header.frame_id == "imu_link" and m.orientation_covariance[0] == -1.0
    assert m.angular_velocity_covariance[0] == pytest.approx(drive.cfg.rig.imu_noise.gyro_noise**2 * 100.0)
    assert 9.0 < m.linear_acceleration.z < 10.6  # specific force: gravity up
    tf = msgs["/tf_static"][0][1].transforms
    assert [(t.header.frame_id, t.child_frame_id) for t in tf] == [
        ("base_link", "imu_link"),
        ("base_link", "camera_optical_frame"),
    ]
    assert tf[1].transform.translation.z == pytest.approx(0.72)
    odom = msgs["/ground_truth/odom"][1][1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert 5.0 <= odom.twist.twist.linear.x <= 15.0 and abs(odom.twist.twist.linear.y) < 1.0


def test_compressed_png_matches_raw_and_workers_are_identical(tmp_path: Path) -> None:
    raw = write_bag(small_drive(frames=3), tmp_path / "raw", progress=False)
    comp = write_bag(small_drive(frames=3), tmp_path / "png", compressed="png", progress=False, workers=2)
    assert raw["/camera/image_raw"] == comp["/camera/image_raw/compressed"] == 3
    import cv2

    _, a = _read(tmp_path / "raw")
    _, b = _read(tmp_path / "png")
    for (_, ma), (_, mb) in zip(a["/camera/image_raw"], b["/camera/image_raw/compressed"], strict=True):
        rgb = np.frombuffer(bytes(ma.data), np.uint8).reshape(48, 160, 3)
        dec = cv2.imdecode(np.frombuffer(bytes(mb.data), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
        assert np.array_equal(rgb, dec)


def test_bad_options_are_refused(tmp_path: Path) -> None:
    with pytest.raises(SynthError, match="at least 3 frames"):
        small_drive(frames=2)
    with pytest.raises(SynthError, match="--imu-rate 5000"):
        small_drive(imu_rate_hz=5000.0)
    (tmp_path / "exists").mkdir()
    from dynadepth_core.cli.main import main

    assert main(["synth", "--out", str(tmp_path / "exists"), "--frames", "3"]) == 2
