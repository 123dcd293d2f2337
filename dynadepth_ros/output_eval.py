"""Score a bag of the node's outputs (recorded over DDS, or written by ``dynadepth replay``) against GT.

Used by the demo and the DDS tests. Reads two bags with :class:`dynadepth_core.data.bag_reader.BagReader`
(no ROS runtime): the *output* bag (``~/depth`` 32FC1, ``~/odometry``, ``/diagnostics``) and the
*input* bag with ground truth (``/ground_truth/depth``, ``/ground_truth/odom``). Depth images are
matched to GT by header stamp and scored with :mod:`dynadepth_core.evaluation.metrics` (per image,
then averaged over images, metric and median-scaled); odometry by RPE of consecutive
``base_link`` poses (``T_odom_base``) against GT interpolated to the same stamps.
``stamps`` restricts the scoring to given frames, so two runs are compared on the same frames.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.convert import depth_msg_to_m, odometry_msg_arrays
from dynadepth_core.data.ground_truth import interpolate_odometry, relative_pose
from dynadepth_core.data.schema import DEFAULT_TOPICS, BagTopics
from dynadepth_core.evaluation.metrics import DepthAccumulator
from dynadepth_core.evaluation.pose_metrics import rpe

NODE_TOPICS = {
    "depth": "/depth_node/depth",
    "odometry": "/depth_node/odometry",
    "ego_motion": "/depth_node/ego_motion",
    "diagnostics": "/diagnostics",
}


@dataclass
class NodeOutputs:
    """What one output bag holds, keyed by the image stamp (int ns).

    depth: {stamp: (H, W) float32 m}; frame_ids: {stamp: frame id of the depth}; encodings;
    odom: {stamp: (T_odom_base (4, 4), pose cov (36,) ROS order, twist cov (36,))};
    diagnostics: the key/values of the last /diagnostics status; diagnostics_stamps: header stamps
    of every /diagnostics message. depth_stamps / odom_stamps: every message's stamp in arrival
    order (a looped bag repeats stamps; the dicts keep the last).
    """

    depth: dict[int, np.ndarray] = field(default_factory=dict)
    frame_ids: dict[int, str] = field(default_factory=dict)
    encodings: set[str] = field(default_factory=set)
    odom: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    diagnostics: dict[str, str] = field(default_factory=dict)
    diagnostics_stamps: list[int] = field(default_factory=list)
    depth_stamps: list[int] = field(default_factory=list)
    odom_stamps: list[int] = field(default_factory=list)
    odom_all: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def read_outputs(bag: Path, topics: dict[str, str] | None = None) -> NodeOutputs:
    """Decode the node's outputs from ``bag`` (topics default :data:`NODE_TOPICS`; absent ones skipped)."""
    names = {**NODE_TOPICS, **(topics or {})}
    out = NodeOutputs()
    with BagReader(bag) as reader:
        have = reader.topics()
        wanted = [t for t in (names["depth"], names["odometry"], names["diagnostics"]) if t in have]
        for topic, _bag_ns, msgtype, raw in reader.raw_messages(wanted):
            msg = reader.deserialize(raw, msgtype)
            if topic == names["depth"]:
                out.depth[_stamp(msg)] = depth_msg_to_m(msg)
                out.depth_stamps.append(_stamp(msg))
                out.frame_ids[_stamp(msg)] = str(msg.header.frame_id)
                out.encodings.add(str(msg.encoding))
            elif topic == names["odometry"]:
                _, T_ob, _, _ = odometry_msg_arrays(msg)
                entry = (T_ob, np.asarray(msg.pose.covariance, np.float64),
                         np.asarray(msg.twist.covariance, np.float64))
                out.odom[_stamp(msg)] = entry
                out.odom_stamps.append(_stamp(msg))
                out.odom_all.append(entry)
            elif topic == names["diagnostics"]:
                out.diagnostics_stamps.append(_stamp(msg))
                for status in msg.status:
                    if "depth" in str(status.name):
                        out.diagnostics = {kv.key: kv.value for kv in status.values}
    return out


@dataclass
class GroundTruth:
    """GT depth per camera stamp and the GT odometry stream of an input bag."""

    depth: dict[int, np.ndarray]
    odom_stamps: np.ndarray
    T_odom_base: np.ndarray
    image_stamps: list[int]


def read_ground_truth(bag: Path, topics: BagTopics = DEFAULT_TOPICS) -> GroundTruth:
    """GT depth images, GT odometry and the image stamps of an input bag in the project schema."""
    depth: dict[int, np.ndarray] = {}
    stamps: list[int] = []
    poses: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    image_topics = {topics.image, topics.image_compressed}
    with BagReader(bag) as reader:
        have = reader.topics()
        wanted = [t for t in (topics.gt_depth, topics.gt_odom, *image_topics) if t in have]
        for topic, _bag_ns, msgtype, raw in reader.raw_messages(wanted):
            if topic in image_topics:
                # only the header stamp is needed: decode the (small) header via the full message
                stamps.append(_stamp(reader.deserialize(raw, msgtype)))
                continue
            msg = reader.deserialize(raw, msgtype)
            if topic == topics.gt_depth:
                depth[_stamp(msg)] = depth_msg_to_m(msg)
            else:
                poses.append(odometry_msg_arrays(msg))
    poses.sort(key=lambda p: p[0])
    odom_stamps = np.array([p[0] for p in poses], dtype=np.int64)
    T = np.stack([p[1] for p in poses]) if poses else np.zeros((0, 4, 4))
    return GroundTruth(depth, odom_stamps, T, sorted(stamps))


def score(
    outputs: NodeOutputs, gt: GroundTruth, stamps: Iterable[int] | None = None, max_depth: float = 80.0
) -> dict[str, Any]:
    """Depth metrics (metric and median-scaled, averaged over images) and odometry RPE on ``stamps``.

    ``stamps`` default: every output depth stamp that has GT depth.
    """
    chosen = sorted(set(outputs.depth) & set(gt.depth) if stamps is None else set(stamps))
    acc = DepthAccumulator(max_depth=max_depth, crop="none")
    for stamp in chosen:
        pred, ref = outputs.depth[stamp], gt.depth[stamp]
        if pred.shape != ref.shape:
            import cv2

            pred = cv2.resize(pred, (ref.shape[1], ref.shape[0]), interpolation=cv2.INTER_NEAREST)
        acc.add(pred, ref)
    result: dict[str, Any] = {"frames_scored": acc.count}
    if acc.count:
        summary = acc.summary()
        result["depth"] = summary
        result["abs_rel_metric"] = float(summary["metric"]["abs_rel"])
        result["abs_rel_median_scaled"] = float(summary["median_scaled"]["abs_rel"])
        result["scale_ratio_mean"] = float(summary["scale_ratio"]["mean"])
    odom_stamps = [s for s in chosen if s in outputs.odom]
    if len(odom_stamps) >= 3 and gt.odom_stamps.size:
        q = np.array(odom_stamps, dtype=np.int64)
        T_gt, _, _ = interpolate_odometry(gt.odom_stamps, gt.T_odom_base, np.zeros((len(gt.odom_stamps), 3)),
                                          np.zeros((len(gt.odom_stamps), 3)), q)
        T_est = np.stack([outputs.odom[s][0] for s in odom_stamps])
        ok = np.isfinite(T_gt).all(axis=(1, 2))
        pairs = ok[:-1] & ok[1:]
        if pairs.any():
            rel_gt = relative_pose(T_gt[:-1], T_gt[1:])[pairs]
            rel_est = relative_pose(T_est[:-1], T_est[1:])[pairs]
            result["odometry"] = rpe(rel_gt, rel_est)
    return result


def replay_outputs(bag: Path, out: Path, node_values: dict[str, Any]) -> NodeOutputs:
    """Run ``dynadepth replay`` on ``bag`` with the estimator config the node builds from ``node_values``.

    ``node_values``: node parameters by dotted name (as given to the node's params file). The
    replay takes the extrinsics from the bag's ``/tf_static`` as the node's parameters should.
    Returns the decoded output bag written to ``out``.
    """
    import yaml

    from dynadepth_core.cli.main import main as dynadepth_main
    from dynadepth_ros.params import params_from_values

    config = params_from_values(node_values).estimator
    config_file = out.parent / f"{out.name}.estimator.yaml"
    config_file.write_text(yaml.safe_dump(config.to_dict()))
    code = dynadepth_main(["replay", "--bag", str(bag), "--out", str(out), "--config", str(config_file),
                           "--no-progress", "--overwrite"])
    if code != 0:
        raise RuntimeError(f"dynadepth replay exited with {code} on {bag}")
    return read_outputs(out)
