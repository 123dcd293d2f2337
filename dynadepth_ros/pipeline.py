"""Building blocks to run node + recorder + player as processes (the demo, the DDS tests, the benchmark).

* :func:`rig_parameters`: the node's extrinsics parameters from a bag's ``/tf_static``.
* :func:`write_params_file`: a ``--params-file`` YAML: defaults of :data:`dynadepth_ros.params.PARAMETERS`
  plus overrides given by dotted name.
* :func:`node_command`, :func:`recorder_command`, :func:`player_command`: argument lists for
  ``subprocess`` (``python -m`` so no console script or ``ros2 run`` is needed).
* :func:`isolated_ros_env`: an environment with its own ``ROS_DOMAIN_ID`` and localhost discovery.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.convert import tf_static_to_transforms
from dynadepth_core.data.rig import rig_from_tf
from dynadepth_core.data.schema import DEFAULT_TOPICS, BagTopics
from dynadepth_ros.output_eval import NODE_TOPICS
from dynadepth_ros.params import PARAMETERS, SPECS

NODE_OUTPUT_TOPICS = (
    NODE_TOPICS["depth"],
    "/depth_node/depth/camera_info",
    NODE_TOPICS["odometry"],
    NODE_TOPICS["ego_motion"],
    NODE_TOPICS["diagnostics"],
)


def rig_parameters(bag: Path, topics: BagTopics = DEFAULT_TOPICS) -> dict[str, list[float]]:
    """``{"T_cam_imu": 16 floats, "T_base_imu": 16 floats}`` from the bag's static transforms ({} if none)."""
    transforms: list[tuple[str, str, np.ndarray]] = []
    with BagReader(bag) as reader:
        if topics.tf_static not in reader.topics():
            return {}
        for _topic, _bag_ns, msgtype, raw in reader.raw_messages([topics.tf_static]):
            transforms += tf_static_to_transforms(reader.deserialize(raw, msgtype))
    rig = rig_from_tf(transforms)
    out = {"T_cam_imu": [float(v) for v in rig.T_cb.reshape(16)]}
    if rig.T_base_imu is not None:
        out["T_base_imu"] = [float(v) for v in rig.T_base_imu.reshape(16)]
    return out


def write_params_file(path: Path, values: dict[str, Any], node_name: str = "depth_node") -> Path:
    """Write a ``--params-file`` with every parameter's default overridden by ``values`` (dotted names)."""
    unknown = sorted(set(values) - set(SPECS) - {"use_sim_time"})
    if unknown:
        raise ValueError(f"unknown depth_node parameter(s) {unknown}")
    nested: dict[str, Any] = {}
    flat = {spec.name: spec.default for spec in PARAMETERS}
    flat.update(values)
    for name, value in flat.items():
        parts = name.split(".")
        cursor = nested
        for part in parts[:-1]:
            cursor = cursor.setdefault(part, {})
        cursor[parts[-1]] = value
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({node_name: {"ros__parameters": nested}}, sort_keys=False))
    return path


def input_remaps(topics: BagTopics = DEFAULT_TOPICS) -> list[str]:
    """``-r`` remaps of the node's relative input names onto the project's bag schema."""
    pairs = {
        "image": topics.image,
        "image/compressed": topics.image_compressed,
        "camera_info": topics.camera_info,
        "imu": topics.imu,
        "gnss/velocity": topics.gnss_velocity,
    }
    out: list[str] = []
    for src, dst in pairs.items():
        out += ["-r", f"{src}:={dst}"]
    return out


def node_command(params_file: Path, topics: BagTopics = DEFAULT_TOPICS, extra: Sequence[str] = ()) -> list[str]:
    """``python -m dynadepth_ros.depth_node --ros-args --params-file ... -r ...``."""
    return [sys.executable, "-m", "dynadepth_ros.depth_node", "--ros-args", "--params-file", str(params_file),
            *input_remaps(topics), *extra]


def recorder_command(out: Path, topics: Sequence[str] = NODE_OUTPUT_TOPICS, extra: Sequence[str] = ()) -> list[str]:
    """``python -m dynadepth_ros.bag_recorder --out OUT TOPICS...``."""
    return [sys.executable, "-m", "dynadepth_ros.bag_recorder", "--out", str(out), *extra, *topics]


def player_command(
    bag: Path, rate: float = 1.0, loop: int = 1, topics: Sequence[str] | None = None, wait_topics: Sequence[str] = (),
    extra: Sequence[str] = (),
) -> list[str]:
    """``python -m dynadepth_ros.bag_player BAG --rate R --loop N [--topics ...] [--wait-topics ...]``."""
    cmd = [sys.executable, "-m", "dynadepth_ros.bag_player", str(bag), "--rate", str(rate), "--loop", str(loop)]
    if topics:
        cmd += ["--topics", *topics]
    if wait_topics:
        cmd += ["--wait-topics", *wait_topics]
    return cmd + list(extra)


def isolated_ros_env(domain_id: int, extra: dict[str, str] | None = None) -> dict[str, str]:
    """The current environment with its own DDS domain, localhost-only discovery and the venv on AMENT_PREFIX_PATH."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    prefix = env.get("AMENT_PREFIX_PATH", "")
    if sys.prefix not in prefix.split(":"):
        env["AMENT_PREFIX_PATH"] = f"{sys.prefix}:{prefix}" if prefix else sys.prefix
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra or {})
    return env
