"""BagWriter: round trips in both storages, QoS of /tf_static, atomicity, refusal of existing output."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.bag_writer import (
    IMAGE,
    IMU,
    TF_MESSAGE,
    BagWriter,
    image_msg,
    imu_msg,
    tf_static_msg,
)
from dynadepth_core.data.errors import BagError
from dynadepth_core.data.schema import DEFAULT_TOPICS as TOPICS
from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag

SPEC = ToyBagSpec(frames=8, width=64, height=32, imu_rate_hz=100.0)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_toy_bag_reads_back_topics_counts_and_stamps(tmp_path: Path, storage: str) -> None:
    bag = write_toy_bag(tmp_path / "bag", ToyBagSpec(**{**SPEC.__dict__, "storage": storage}))
    files = sorted(p.name for p in bag.iterdir())
    assert files == ["bag.db3" if storage == "sqlite3" else "bag.mcap", "metadata.yaml"]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 8 and meta["storage_identifier"] == storage
    with BagReader(bag) as reader:
        topics = reader.topics()
        # 0.7 s of IMU at 100 Hz, plus 2 samples before the first frame and 2 after the last
        n_imu = 70 + 1 + 4
        assert topics == {
            TOPICS.tf_static: ("tf2_msgs/msg/TFMessage", 1),
            TOPICS.image: ("sensor_msgs/msg/Image", 8),
            TOPICS.camera_info: ("sensor_msgs/msg/CameraInfo", 8),
            TOPICS.gt_depth: ("sensor_msgs/msg/Image", 8),
            TOPICS.imu: ("sensor_msgs/msg/Imu", n_imu),
            TOPICS.gt_odom: ("nav_msgs/msg/Odometry", n_imu),
            TOPICS.gnss_velocity: ("geometry_msgs/msg/TwistWithCovarianceStamped", 8),  # every 10th odom stamp
        }
        cam = [s for t, s, _ in reader.messages([TOPICS.image])]
        imu = [s for t, s, _ in reader.messages([TOPICS.imu])]
    assert cam == [SPEC.t0_ns + k * 100_000_000 for k in range(8)]
    assert imu[0] == SPEC.t0_ns - 25_000_000 and imu[-1] == SPEC.t0_ns + 715_000_000
    assert np.all(np.diff(imu) == 10_000_000)


def test_tf_static_is_offered_transient_local(tmp_path: Path) -> None:
    bag = write_toy_bag(tmp_path / "bag", SPEC)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    qos = {
        t["topic_metadata"]["name"]: yaml.safe_load(t["topic_metadata"]["offered_qos_profiles"])[0]
        for t in meta["topics_with_message_count"]
    }
    assert qos[TOPICS.tf_static]["durability"] == 1  # TRANSIENT_LOCAL (v8 integer enum)
    assert qos[TOPICS.tf_static]["reliability"] == 1 and qos[TOPICS.tf_static]["depth"] == 1
    assert qos[TOPICS.imu]["durability"] == 2  # VOLATILE


@pytest.mark.parametrize("distro", ["humble", "jazzy", "kilted"])
def test_message_content_round_trip(tmp_path: Path, distro: str) -> None:
    rgb = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    t_base_imu = np.eye(4)
    t_base_imu[:3, 3] = [0.1, -0.2, 0.3]
    with BagWriter(tmp_path / "b", storage="sqlite3", distro=distro) as w:
        w.write("/tf_static", TF_MESSAGE, 5, tf_static_msg([(5, "base_link", "imu_link", t_base_imu)], w.typestore))
        w.write("/img", IMAGE, 1_000_000_007, image_msg(1_000_000_007, "cam", rgb, w.typestore))
        w.write("/imu", IMU, 2_000_000_000, imu_msg(2_000_000_000, "imu_link", [1, 2, 3], [4, 5, 6]))
    with BagReader(tmp_path / "b") as r:
        msgs = {t: (s, m) for t, s, m in r.messages(["/img", "/imu", "/tf_static"])}
    stamp, img = msgs["/img"]
    assert stamp == 1_000_000_007 and img.encoding == "rgb8" and img.step == 15
    assert np.array_equal(np.asarray(img.data).reshape(4, 5, 3), rgb)
    _, imu = msgs["/imu"]
    assert (imu.angular_velocity.z, imu.linear_acceleration.x) == (3.0, 4.0)
    assert imu.orientation_covariance[0] == -1.0  # REP 145: no orientation estimate
    _, tf = msgs["/tf_static"]
    assert tf.transforms[0].child_frame_id == "imu_link"
    assert tf.transforms[0].transform.translation.y == pytest.approx(-0.2)


def test_exception_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError, match="boom"), BagWriter(tmp_path / "bag") as w:
        w.write("/imu", IMU, 10, imu_msg(10, "imu_link", [0, 0, 0], [0, 0, 9.8]))
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_refuses_existing_output_unless_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "bag"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(BagError, match=r"exists already.*overwrite=True"):
        BagWriter(out)
    # a failed overwrite keeps the old content
    with pytest.raises(RuntimeError), BagWriter(out, overwrite=True) as w:
        w.write("/imu", IMU, 10, imu_msg(10, "imu_link", [0, 0, 0], [0, 0, 9.8]))
        raise RuntimeError("fail")
    assert (out / "keep.txt").exists()
    with BagWriter(out, overwrite=True) as w:
        w.write("/imu", IMU, 10, imu_msg(10, "imu_link", [0, 0, 0], [0, 0, 9.8]))
    assert sorted(p.name for p in out.iterdir()) == ["bag.mcap", "metadata.yaml"]
    assert [p.name for p in tmp_path.iterdir()] == ["bag"]


def test_bad_arguments_are_named(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="unknown bag storage 'zip'"):
        BagWriter(tmp_path / "a", storage="zip")
    with pytest.raises(BagError, match="unknown ROS 2 distro 'rolling'"):
        BagWriter(tmp_path / "a", distro="rolling")
    with BagWriter(tmp_path / "a") as w:
        with pytest.raises(BagError, match="is a 'sensor_msgs/msg/Imu', not 'sensor_msgs/msg/Image'"):
            w.write("/x", IMAGE, 1, imu_msg(1, "imu", [0, 0, 0], [0, 0, 0]))
        w.write("/x", IMU, 1, imu_msg(1, "imu", [0, 0, 0], [0, 0, 0]))
    with pytest.raises(BagError, match=r"\(H, W, 3\) uint8"):
        image_msg(0, "cam", np.zeros((4, 5), np.uint8))
