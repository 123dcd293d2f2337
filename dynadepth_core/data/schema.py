"""The project's bag schema: default topic names and frame ids (documented in bags/README.md).

Every reader takes a :class:`BagTopics` so each name is configurable (e.g. for bags made by other
converters, see ``config/mappings/``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BagTopics:
    """Topic names of a dynadepth bag."""

    image: str = "/camera/image_raw"
    image_compressed: str = "/camera/image_raw/compressed"
    camera_info: str = "/camera/camera_info"
    imu: str = "/imu/data"
    tf_static: str = "/tf_static"
    gt_depth: str = "/ground_truth/depth"
    gt_odom: str = "/ground_truth/odom"
    gnss_velocity: str = "/gnss/velocity"


@dataclass(frozen=True)
class FrameIds:
    """Frame ids (REP 105 / REP 103)."""

    odom: str = "odom"
    base: str = "base_link"
    imu: str = "imu_link"
    camera: str = "camera_optical_frame"
    enu: str = "enu"


DEFAULT_TOPICS = BagTopics()
DEFAULT_FRAMES = FrameIds()
