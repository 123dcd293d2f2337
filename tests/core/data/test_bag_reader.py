"""BagReader: clear errors, header-stamp order, raw storage files and ROS 1 bags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.bag_writer import IMU, BagWriter, imu_msg
from dynadepth_core.data.convert import imu_msg_arrays
from dynadepth_core.data.errors import BagError
from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag


def test_missing_path_and_metadata(tmp_path: Path) -> None:
    with pytest.raises(BagError, match=r"bag .*nope does not exist"):
        BagReader(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match=r"without metadata\.yaml"):
        BagReader(tmp_path / "empty")
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(BagError, match=r"unrecognised bag file type '\.txt'"):
        BagReader(tmp_path / "x.txt")


def test_unknown_topic_names_the_available_ones(tmp_path: Path) -> None:
    bag = write_toy_bag(tmp_path / "bag", ToyBagSpec(frames=3, with_gt=False))
    with BagReader(bag) as r, pytest.raises(BagError, match=r"/cam/left not in bag .*available: /camera/camera_info, "):
        list(r.messages(["/cam/left"]))


def test_damaged_metadata_is_a_bag_error(tmp_path: Path) -> None:
    bag = write_toy_bag(tmp_path / "bag", ToyBagSpec(frames=3))
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 8}\n")
    with pytest.raises(BagError, match="cannot open bag"):
        BagReader(bag).open()


def test_messages_come_in_header_stamp_order(tmp_path: Path) -> None:
    # bag time = receive time; header stamps lag by up to 30 ms and are out of bag order
    lags = [0, 30, 5, 25, 0, 10]
    with BagWriter(tmp_path / "b") as w:
        for i, lag in enumerate(lags):
            bag_ns = 1_000_000_000 + i * 10_000_000
            w.write("/imu", IMU, bag_ns, imu_msg(bag_ns - lag * 1_000_000, "imu", [i, 0, 0], [0, 0, 0]))
    with BagReader(tmp_path / "b") as r:
        got = [(s, int(m.angular_velocity.x)) for _, s, m in r.messages(["/imu"])]
        no_window = [int(m.angular_velocity.x) for _, _, m in r.messages(["/imu"], reorder_window_ns=0)]
    # header stamps (ms after 1 s): 0, -20, 15, 5, 40, 40 -> sorted, ties in arrival order
    assert [i for _, i in got] == [1, 0, 3, 2, 4, 5]
    assert [s for s, _ in got] == sorted(s for s, _ in got)
    assert no_window == [0, 1, 2, 3, 4, 5]  # without a window: bag-time order


def test_bare_mcap_file_opens(tmp_path: Path) -> None:
    bag = write_toy_bag(tmp_path / "bag", ToyBagSpec(frames=3))
    with BagReader(bag / "bag.mcap") as r:
        assert r.topics()["/camera/image_raw"] == ("sensor_msgs/msg/Image", 3)


def test_ros1_bag_with_default_typestore(tmp_path: Path) -> None:
    ts = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "drive.bag"
    with Ros1Writer(path) as w:
        conn = w.add_connection("/imu/data", "sensor_msgs/msg/Imu", typestore=ts)
        for i in range(3):
            stamp = 5_000_000_000 + i * 10_000_000
            t = ts.types["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
            hdr = ts.types["std_msgs/msg/Header"](seq=i, stamp=t, frame_id="imu_link")
            vec = ts.types["geometry_msgs/msg/Vector3"]
            q = ts.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
            msg = ts.types["sensor_msgs/msg/Imu"](
                header=hdr, orientation=q, orientation_covariance=np.zeros(9),
                angular_velocity=vec(x=0.1 * i, y=0.0, z=0.0), angular_velocity_covariance=np.zeros(9),
                linear_acceleration=vec(x=0.0, y=0.0, z=9.8), linear_acceleration_covariance=np.zeros(9),
            )
            w.write(conn, stamp, ts.serialize_ros1(msg, "sensor_msgs/msg/Imu"))
    with BagReader(path) as r:
        assert r.is_ros1 and r.topics() == {"/imu/data": ("sensor_msgs/msg/Imu", 3)}
        out = [imu_msg_arrays(m) for _, _, m in r.messages(["/imu/data"])]
    assert [o[0] for o in out] == [5_000_000_000, 5_010_000_000, 5_020_000_000]
    assert out[2][1][0] == pytest.approx(0.2) and out[2][2][2] == pytest.approx(9.8)


def test_mixing_ros1_and_ros2_is_refused(tmp_path: Path) -> None:
    bag = write_toy_bag(tmp_path / "bag", ToyBagSpec(frames=2))
    (tmp_path / "a.bag").write_bytes(b"")
    with pytest.raises(BagError, match="cannot mix ROS 1"):
        BagReader([tmp_path / "a.bag", bag])
