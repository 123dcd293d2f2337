"""Offline replay: run the estimator over a bag and write the node's output topics into a new bag.

``replay_bag`` reads images (raw or compressed), camera_info and IMU from a bag in header-stamp
order (``data.BagReader``), takes the extrinsics from ``/tf_static`` (or a rig YAML), feeds the
:class:`~dynadepth_core.estimator.Estimator` exactly as the node does, and writes with
``data.BagWriter`` (atomic):

  ``/depth_node/depth``              sensor_msgs/Image 32FC1 metres, NaN invalid, the input image's header
  ``/depth_node/depth/camera_info``  sensor_msgs/CameraInfo matching the depth image
  ``/depth_node/odometry``           nav_msgs/Odometry odom -> base_link, covariances in REP 103 order
  ``/depth_node/ego_motion``         geometry_msgs/PoseWithCovarianceStamped, ``T_ck_ck1`` in the camera
                                     frame of frame k (not written for first frames: no motion yet)

The result is deterministic: same bag, same options, same messages.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.bag_writer import CAMERA_INFO, IMAGE, ODOMETRY, BagWriter, camera_info_msg, depth_msg
from dynadepth_core.data.bag_writer import odometry_msg as build_odometry_msg
from dynadepth_core.data.convert import (
    camera_info_calibration,
    compressed_to_rgb,
    image_msg_to_rgb,
    imu_msg_arrays,
    tf_static_to_transforms,
)
from dynadepth_core.data.errors import RigError
from dynadepth_core.data.rig import Rig, TfTree, load_rig_yaml
from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS, BagTopics, FrameIds
from dynadepth_core.estimator.config import EstimatorConfig
from dynadepth_core.estimator.errors import EstimatorInputError
from dynadepth_core.estimator.estimator import Estimator
from dynadepth_core.estimator.types import EstimatorResult, cov_to_ros
from dynadepth_core.geometry.so3 import matrix_to_quat
from dynadepth_core.geometry.undistort import CameraCalibration

POSE_WITH_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"


@dataclass(frozen=True)
class OutputTopics:
    """Topic names the node publishes (``~`` = ``/depth_node``)."""

    depth: str = "/depth_node/depth"
    depth_info: str = "/depth_node/depth/camera_info"
    odometry: str = "/depth_node/odometry"
    ego_motion: str = "/depth_node/ego_motion"


@dataclass
class ReplaySummary:
    """What a replay did: counts per output topic, frames, wall time, estimator counters."""

    bag: str
    out: str
    frames_in: int = 0
    frames_out: int = 0
    vision_only: int = 0
    resets: int = 0
    imu_samples: int = 0
    wall_s: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)
    precision: str = ""
    input_size: tuple[int, int] = (0, 0)
    rig_source: str = ""

    @property
    def rate_hz(self) -> float:
        """Frames processed per wall-clock second."""
        return self.frames_out / self.wall_s if self.wall_s > 0 else 0.0


def rig_from_bag(reader: BagReader, topics: BagTopics, frames: FrameIds) -> Rig | None:
    """``T_cb`` (and ``T_base_imu``) from the bag's ``/tf_static``; None when it has no such topic."""
    if topics.tf_static not in reader.topics():
        return None
    tree = TfTree()
    for _, _, msg in reader.messages([topics.tf_static]):
        for parent, child, T_pc in tf_static_to_transforms(msg):
            tree.add(parent, child, T_pc)
    T_cb = tree.lookup(frames.camera, frames.imu)
    T_base_imu = tree.lookup(frames.base, frames.imu) if frames.base in tree.frames else None
    return Rig(T_cb=T_cb, source=f"{topics.tf_static} of {reader.name}", T_base_imu=T_base_imu)


def _first_frame_ids(reader: BagReader, topic: str) -> str | None:
    for _, _, msg in reader.messages([topic]):
        return str(msg.header.frame_id).lstrip("/") or None
    return None


def _pose_cov_msg(bag: BagWriter, stamp_ns: int, frame_id: str, T: np.ndarray, cov_ros: np.ndarray) -> Any:
    types = bag.typestore.types
    stamp = types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
    q = matrix_to_quat(torch.from_numpy(np.ascontiguousarray(T[:3, :3]))).numpy()
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )
    pwc = types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov_ros.reshape(36).copy())
    return types[POSE_WITH_COV](header=header, pose=pwc)


def write_result(bag: BagWriter, result: EstimatorResult, camera_frame: str, frames: FrameIds,
                 out: OutputTopics) -> None:
    """Write the node's output messages of one result (see the module docstring)."""
    stamp = int(result.stamp_ns)
    h, w = result.depth.shape
    ts = bag.typestore
    bag.write(out.depth, IMAGE, stamp, depth_msg(stamp, camera_frame, result.depth, typestore=ts))
    bag.write(out.depth_info, CAMERA_INFO, stamp, camera_info_msg(stamp, camera_frame, result.K, w, h, typestore=ts))
    T = result.T_odom_base
    q = matrix_to_quat(torch.from_numpy(np.ascontiguousarray(T[:3, :3]))).numpy()
    odom = build_odometry_msg(
        stamp, frames.odom, frames.base, T[:3, 3], q, result.twist[3:], result.twist[:3],
        pose_cov=cov_to_ros(result.cov_pose), twist_cov=cov_to_ros(result.cov_twist), typestore=ts,
    )
    bag.write(out.odometry, ODOMETRY, stamp, odom)
    if not result.flags.first_frame:
        msg = _pose_cov_msg(bag, stamp, camera_frame, result.T_ck_ck1, cov_to_ros(result.cov_ck_ck1))
        bag.write(out.ego_motion, POSE_WITH_COV, stamp, msg)


def replay_bag(
    bag_path: str | Path,
    out_path: str | Path,
    config: EstimatorConfig,
    *,
    topics: BagTopics = DEFAULT_TOPICS,
    frames: FrameIds = DEFAULT_FRAMES,
    out_topics: OutputTopics = OutputTopics(),
    rig_yaml: str | Path | None = None,
    use_imu: bool = True,
    max_frames: int | None = None,
    storage: str = "mcap",
    overwrite: bool = False,
    model: torch.nn.Module | None = None,
    progress: Callable[[int], None] | None = None,
) -> ReplaySummary:
    """Run the estimator over ``bag_path`` and write its outputs to ``out_path`` (module docstring).

    ``config.T_cb``/``T_base_imu``/``time_offset_ns`` are replaced by the rig (``rig_yaml``, else the
    bag's ``/tf_static``); ``use_imu=False`` replays vision-only. ``progress(n)`` is called per image.
    """
    t_start = time.perf_counter()
    summary = ReplaySummary(bag=str(bag_path), out=str(out_path))
    with BagReader(bag_path) as reader:
        have = reader.topics()
        image_topic = topics.image if topics.image in have else topics.image_compressed
        reader.check_topics([image_topic, topics.camera_info])
        use_imu = use_imu and topics.imu in have
        camera_frame = _first_frame_ids(reader, image_topic) or frames.camera
        info_frame = _first_frame_ids(reader, topics.camera_info) or camera_frame
        imu_frame = (_first_frame_ids(reader, topics.imu) if use_imu else None) or frames.imu
        rig_frames = FrameIds(odom=frames.odom, base=frames.base, imu=imu_frame, camera=info_frame)
        cfg = _with_rig(config, reader, topics, rig_frames, rig_yaml, use_imu, summary)
        est = Estimator(cfg, model=model)
        summary.precision, summary.input_size = est.precision, est.input_size
        K: CameraCalibration | None = None  # distorted cameras are undistorted by the estimator's intake
        for _, _, msg in reader.messages([topics.camera_info]):
            K = camera_info_calibration(msg)  # an image before the first camera_info uses the first one
            break
        compressed = image_topic == topics.image_compressed
        wanted = [image_topic, topics.camera_info] + ([topics.imu] if use_imu else [])
        frame_ids: dict[int, str] = {}
        stopping = False
        with BagWriter(out_path, storage=storage, overwrite=overwrite) as bag:
            for topic, stamp_ns, msg in reader.messages(wanted):
                if stopping and (topic != topics.imu or est.pending_frames == 0):
                    if est.pending_frames == 0:
                        break
                    continue  # past --max-frames: only let IMU cover the frames still waiting
                if topic == topics.imu:
                    t, gyro, accel = imu_msg_arrays(msg)
                    est.feed_imu(t, gyro, accel)
                    summary.imu_samples += 1
                    results = est.poll()
                elif topic == topics.camera_info:
                    K = camera_info_calibration(msg)
                    continue
                else:
                    if max_frames is not None and summary.frames_in >= max_frames:
                        stopping = True
                        continue
                    rgb = compressed_to_rgb(msg) if compressed else image_msg_to_rgb(msg)
                    assert K is not None
                    frame_ids[stamp_ns] = str(msg.header.frame_id).lstrip("/") or camera_frame
                    summary.frames_in += 1
                    results = est.feed_image(stamp_ns, rgb, K)
                    if progress is not None:
                        progress(1)
                for res in results:
                    write_result(bag, res, frame_ids.pop(res.stamp_ns, camera_frame), frames, out_topics)
            for res in est.flush():
                write_result(bag, res, frame_ids.pop(res.stamp_ns, camera_frame), frames, out_topics)
            summary.counts = dict(bag.counts)
    stats = est.stats
    summary.frames_out = stats.frames_processed
    summary.vision_only = stats.frames_vision_only
    summary.resets = stats.resets
    summary.wall_s = time.perf_counter() - t_start
    return summary


def _with_rig(config: EstimatorConfig, reader: BagReader, topics: BagTopics, frames: FrameIds,
              rig_yaml: str | Path | None, use_imu: bool, summary: ReplaySummary) -> EstimatorConfig:
    """The config with the rig's extrinsics and clock offset filled in."""
    rig = load_rig_yaml(rig_yaml) if rig_yaml is not None else None
    if rig is None:
        try:
            rig = rig_from_bag(reader, topics, frames)
        except RigError as err:
            if use_imu:
                raise EstimatorInputError(f"{err}; or pass --rig RIG.yaml with T_cb") from err
    if rig is None:
        if use_imu:
            raise EstimatorInputError(
                f"bag {reader.name} has no {topics.tf_static} for the camera-IMU extrinsics: pass --rig RIG.yaml"
                " (T_cb or T_base_imu + T_base_camera) or --no-imu"
            )
        summary.rig_source = "none (vision-only)"
        return config
    summary.rig_source = rig.source
    values = config.to_dict()
    values["T_cb"] = rig.T_cb.reshape(-1).tolist()
    if rig.T_base_imu is not None:
        values["T_base_imu"] = rig.T_base_imu.reshape(-1).tolist()
    if rig_yaml is not None and rig.time_offset_ns:
        values["time_offset_ns"] = rig.time_offset_ns
    return EstimatorConfig.from_dict(values)
