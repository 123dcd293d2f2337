"""What the evaluator learns about a bag before the pass: topics, intrinsics, extrinsics, ground truth.

Topic names come, in this order, from the command line (``--image-topic`` ...), a topic mapping
(``--topics kitti2bag|kitti2mcap|dynadepth_kitti|FILE.yaml``, else detected from the bag's topics,
:mod:`dynadepth_core.data.topic_mapping`), and the project schema
(:data:`~dynadepth_core.data.schema.DEFAULT_TOPICS`). When the configured camera topic is missing the
first colour image topic is used (with a warning), its CameraInfo is the sibling ``.../camera_info``,
and a bag without a depth-image topic but with one PointCloud2 topic gets lidar ground truth.

Ground-truth poses: ``nav_msgs/Odometry`` on ``gt_odom``, or, for bags from other converters, the
``odom -> base`` transforms on a ``tf2_msgs/TFMessage`` topic (the mapping's ``gt_tf``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from dynadepth_core.data.schema import DEFAULT_FRAMES, BagTopics, FrameIds
from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.tf_tree import StaticTfTree
from dynadepth_core.geometry.undistort import CameraCalibration

__all__ = ["COMPRESSED_TYPES", "POINTCLOUD2", "BagContext"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/Image")
COMPRESSED_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo")
POINTCLOUD2 = ("sensor_msgs/msg/PointCloud2", "sensor_msgs/PointCloud2")

Available = dict[str, tuple[str, int]]


def _of_type(available: Available, types: tuple[str, ...]) -> list[str]:
    return sorted(t for t, (msgtype, _) in available.items() if msgtype in types)


def _pick_image_topic(available: Available, topics: BagTopics, warn: Callable[[str], None]) -> str:
    """The configured camera topic, else the first colour image topic (e.g. /camera_02/image_raw)."""
    for name in (topics.image, topics.image_compressed):
        if name in available:
            return name
    candidates = [t for t in _of_type(available, IMAGE_TYPES) if "depth" not in t.lower()]
    candidates += [t for t in _of_type(available, COMPRESSED_TYPES) if "depth" not in t.lower()]
    if not candidates:
        raise EvaluationError(
            f"no camera topic {topics.image} or {topics.image_compressed} in the bag; available: "
            f"{', '.join(sorted(available))} (pass the camera topic with --image-topic)"
        )
    warn(f"no {topics.image} in the bag: using the camera topic {candidates[0]} (set --image-topic to change)")
    return candidates[0]


def _pick_info_topic(available: Available, topics: BagTopics, image_topic: str) -> str | None:
    """The configured CameraInfo topic, else the image topic's sibling ``.../camera_info``."""
    if topics.camera_info in available:
        return topics.camera_info
    sibling = image_topic.removesuffix("/compressed").rsplit("/", 1)[0] + "/camera_info"
    if sibling in available:
        return sibling
    infos = _of_type(available, CAMERA_INFO_TYPES)
    return infos[0] if len(infos) == 1 else None


class BagContext:
    """Static facts of one bag, read before the evaluation pass (see module docstring)."""

    def __init__(
        self, reader: Any, topics: BagTopics, gt_topic: str | None, mapping: str | None, warn: Callable[[str], None]
    ) -> None:
        from dynadepth_core.data.convert import (
            camera_info_calibration,
            camera_info_K,
            camera_info_size,
            tf_static_to_transforms,
        )
        from dynadepth_core.data.topic_mapping import resolve_topics

        self.available: Available = reader.topics()
        topics, found = resolve_topics(topics, mapping, self.available)
        self.mapping_name = found.name if found is not None else "none"
        self.frames: FrameIds = found.frames if found is not None else DEFAULT_FRAMES
        low_rate = found.low_rate_warning() if found is not None else None
        if low_rate:
            warn(low_rate)
        self.topics = topics
        self.image_topic = _pick_image_topic(self.available, topics, warn)
        self.compressed = self.available[self.image_topic][0] in COMPRESSED_TYPES
        self.image_count = self.available[self.image_topic][1]
        self.tree = StaticTfTree()
        if topics.tf_static in self.available:
            for _, _, msg in reader.messages([topics.tf_static]):
                for parent, child, t_pc in tf_static_to_transforms(msg):
                    self.tree.add(parent, child, t_pc)
        self.K: np.ndarray | None = None
        self.calibration: CameraCalibration | None = None
        self.size: tuple[int, int] | None = None
        self.camera_frame = ""
        info_topic = _pick_info_topic(self.available, topics, self.image_topic)
        if info_topic is not None:
            for _, _, msg in reader.messages([info_topic]):
                self.K, self.size = camera_info_K(msg), camera_info_size(msg)
                self.calibration = camera_info_calibration(msg)  # the estimator undistorts a distorted camera
                self.camera_frame = str(msg.header.frame_id).lstrip("/")
                break
        if self.K is None:
            raise EvaluationError(
                f"no CameraInfo for {self.image_topic} (tried {topics.camera_info} and its sibling .../camera_info): "
                "the evaluator needs the intrinsics K; pass --camera-info-topic"
            )
        self.imu_topic = topics.imu if topics.imu in self.available else None
        self.imu_frame = ""
        if self.imu_topic is not None:
            for _, _, msg in reader.messages([self.imu_topic]):
                self.imu_frame = str(msg.header.frame_id).lstrip("/")
                break
        else:
            warn(f"no IMU topic {topics.imu} in the bag: the estimator runs vision-only")
        self.T_cb = np.eye(4)
        if self.imu_frame and self.camera_frame:
            try:
                self.T_cb = self.tree.lookup(self.camera_frame, self.imu_frame)
            except EvaluationError as err:
                warn(f"{err}; using T_cam_imu = identity, the IMU-only and fused motion will be wrong")
        # GNSS velocity (optional sensor; the estimator uses its speed when the topic exists)
        self.gnss_topic = topics.gnss_velocity if topics.gnss_velocity in self.available else None
        self._pick_ground_truth(gt_topic, found.velodyne if found is not None else None,
                                found.gt_tf if found is not None else None, warn)

    def _pick_ground_truth(
        self, gt_topic: str | None, velodyne: str | None, gt_tf: str | None, warn: Callable[[str], None]
    ) -> None:
        wanted = gt_topic or self.topics.gt_depth
        self.gt_topic = wanted if wanted in self.available else None
        if gt_topic and self.gt_topic is None:
            raise EvaluationError(
                f"--gt-topic {gt_topic} is not in the bag; available: {', '.join(sorted(self.available))}"
            )
        if self.gt_topic is None:
            clouds = _of_type(self.available, POINTCLOUD2)
            cloud = velodyne if velodyne in self.available else (clouds[0] if len(clouds) == 1 else None)
            if cloud is not None:
                self.gt_topic = cloud
                warn(f"no {self.topics.gt_depth} in the bag: projecting the lidar scans of {cloud} as ground truth")
        self.gt_is_cloud = self.gt_topic is not None and self.available[self.gt_topic][0] in POINTCLOUD2
        self.odom_topic = self.topics.gt_odom if self.topics.gt_odom in self.available else None
        self.gt_tf_topic = gt_tf if self.odom_topic is None and gt_tf in self.available else None
        if self.odom_topic is None and self.gt_tf_topic is None:
            warn(f"no ground-truth odometry ({self.topics.gt_odom}) in the bag: ego-motion is not scored")

    def topics_to_read(self) -> list[str]:
        """The streamed topics (image, IMU, GNSS velocity, ground truth), without duplicates."""
        names = [self.image_topic, self.imu_topic, self.gnss_topic, self.gt_topic, self.odom_topic, self.gt_tf_topic]
        return list(dict.fromkeys(n for n in names if n is not None))
