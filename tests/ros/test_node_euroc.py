"""depth_node over real DDS on the converted real EuRoC sample: mono8, radtan-distorted, 200 Hz IMU.

The sample (../shared/data/real/euroc_10frames) goes through ``dynadepth euroc2bag``; a feeder node in its
own rclpy context publishes the bag's serialised messages (deserialised by rclpy, as a real player would)
to an in-process DepthNode running its own inference thread, and subscribes to its outputs.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image, Imu

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.convert import depth_msg_to_m, tf_static_to_transforms
from dynadepth_core.data.euroc.converter import EurocOptions, convert_asl
from dynadepth_core.data.rig import rig_from_tf
from dynadepth_core.data.topic_mapping import load_mapping
from dynadepth_ros import conversions as conv
from tests.real_data import real_folder
from tests.ros.node_factory import depth_node_factory

pytestmark = [pytest.mark.dds, pytest.mark.xdist_group("node_euroc")]

BASE = ["checkpoint:=random", "input_width:=96", "input_height:=64", "precision:=fp32", "backend:=eager",
        "frame_queue:=32", "qos.image.reliability:=reliable", "qos.image.depth:=32",
        "qos.camera_info.reliability:=reliable", "qos.imu.reliability:=reliable", "qos.imu.depth:=500"]
INPUTS = {"/cam0/image_raw": ("/image", Image), "/cam0/camera_info": ("/camera_info", CameraInfo),
          "/imu0": ("/imu", Imu)}


def _matrix_param(name: str, T: np.ndarray) -> str:
    return f"{name}:=[{', '.join(repr(float(v)) for v in T.reshape(16))}]"


def _spin(executor: SingleThreadedExecutor, stop: threading.Event) -> None:
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.02)


def test_node_publishes_depth_of_every_frame_with_the_pinhole_camera_info(tmp_path: Path) -> None:
    bag = tmp_path / "euroc"
    convert_asl(EurocOptions(asl_dir=real_folder("euroc_10frames"), out_dir=bag, progress=False))
    with BagReader(bag) as reader:
        tf = [x for _, _, m in reader.messages(["/tf_static"]) for x in tf_static_to_transforms(m)]
        stream = [(topic, bag_ns, bytes(raw)) for topic, bag_ns, _, raw in reader.raw_messages(list(INPUTS))]
        P = np.asarray(next(iter(reader.messages(["/cam0/camera_info"])))[2].p).reshape(3, 4)
    stream.sort(key=lambda x: x[1])
    image_stamps = [ns for topic, ns, _ in stream if topic == "/cam0/image_raw"]
    rig = rig_from_tf(tf, load_mapping("euroc").frames)
    assert rig.T_base_imu is not None
    params = [_matrix_param("T_cam_imu", rig.T_cb), _matrix_param("T_base_imu", rig.T_base_imu)]

    depth: dict[int, Any] = {}
    infos: dict[int, Any] = {}
    stop = threading.Event()
    with depth_node_factory(BASE) as make:
        node = make(*params, inference_thread=True)
        node_exec = SingleThreadedExecutor(context=node.context)
        node_exec.add_node(node)
        context = rclpy.Context()
        rclpy.init(context=context)
        feeder = rclpy.create_node("euroc_feeder", context=context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {src: feeder.create_publisher(kind, dst, qos) for src, (dst, kind) in INPUTS.items()}
        feeder.create_subscription(Image, "/depth_node/depth",
                                   lambda m: depth.update({conv.stamp_to_ns(m.header.stamp): m}), qos)
        feeder.create_subscription(CameraInfo, "/depth_node/depth/camera_info",
                                   lambda m: infos.update({conv.stamp_to_ns(m.header.stamp): m}), qos)
        feed_exec = SingleThreadedExecutor(context=context)
        feed_exec.add_node(feeder)
        threads = [threading.Thread(target=_spin, args=(ex, stop), daemon=True) for ex in (node_exec, feed_exec)]
        for t in threads:
            t.start()
        try:
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not (
                all(p.get_subscription_count() > 0 for p in pubs.values())
                and feeder.count_publishers("/depth_node/depth") > 0
            ):
                time.sleep(0.05)
            assert all(p.get_subscription_count() > 0 for p in pubs.values()), "depth_node did not subscribe"
            time.sleep(0.5)  # discovery of the output subscriptions on the node's side
            for topic, _, raw in stream:
                pubs[topic].publish(deserialize_message(raw, INPUTS[topic][1]))
                time.sleep(0.002 if topic == "/imu0" else 0.02)
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and (len(depth) < len(image_stamps) or len(infos) < len(image_stamps)):
                time.sleep(0.1)
            processed = node._estimator.stats.frames_processed
            est_stats = node._estimator.stats
        finally:
            stop.set()
            for t in threads:
                t.join(timeout=10)
            feed_exec.shutdown()
            feeder.destroy_node()
            rclpy.shutdown(context=context)
            node_exec.shutdown()

    assert len(image_stamps) == 10
    assert processed == len(image_stamps), f"node processed {processed} of {len(image_stamps)} frames"
    assert sorted(depth) == image_stamps  # depth for every frame it processed, with the image's stamp
    # the whole 200 Hz IMU stream arrived and covered every frame (none waited into the vision-only timeout)
    assert est_stats.imu_in == 91 and est_stats.imu_rejected_out_of_order == 0
    assert est_stats.frames_imu_timeout == 0
    msg = depth[image_stamps[-1]]
    assert (msg.encoding, msg.width, msg.height, msg.header.frame_id) == ("32FC1", 752, 480, "cam0_optical_frame")
    arr = depth_msg_to_m(msg)
    assert np.isfinite(arr).mean() > 0.99 and np.nanmin(arr) > 0
    info = infos[image_stamps[-1]]
    np.testing.assert_allclose(np.asarray(info.k).reshape(3, 3), P[:, :3])  # the undistorted pinhole image's K
    assert (info.width, info.height) == (752, 480) and not np.any(np.asarray(info.d))
