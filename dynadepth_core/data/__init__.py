"""dynadepth_core.data: the bag schema, bag writing/reading, converters, rigs and the training dataset.

Modules: ``schema`` (topic names, frame ids), ``bag_writer`` (atomic rosbag2 writer + message
builders), ``bag_reader`` (ROS 1 / ROS 2 reading via rosbags), ``convert`` (messages -> arrays),
``rig`` (T_cb from /tf_static or a rig YAML), ``bag_index`` (one pass + IMU interval checks),
``ground_truth`` (GT camera motion from odometry), ``dataset`` (``BagDataset``), ``sample`` (its
typed ``Sample`` records and ``collate``), ``bag_inspect``
(``dynadepth inspect``), ``toy_bag`` (a tiny analytic bag for tests), ``synthetic/`` (the world).

The main names are importable from here; they load lazily, so ``import dynadepth_core.data.schema``
stays cheap (no torch / rosbags import).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "BagTopics": "schema",
    "FrameIds": "schema",
    "DEFAULT_TOPICS": "schema",
    "DEFAULT_FRAMES": "schema",
    "BagError": "errors",
    "ConvertError": "errors",
    "DatasetError": "errors",
    "RigError": "errors",
    "BagWriter": "bag_writer",
    "BagReader": "bag_reader",
    "BagDataset": "dataset",
    "Rejection": "dataset",
    "Sample": "sample",
    "collate": "sample",
    "Rig": "rig",
    "load_rig_yaml": "rig",
    "rig_from_tf": "rig",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"dynadepth_core.data.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'dynadepth_core.data' has no attribute {name!r}")
