"""A ROS 1 bag laid out like `kitti2bag`'s output is inspected and replayed with the shipped mapping
(evaluation of the same bag: tests/core/evaluation/test_ros1_kitti2bag_eval.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from dynadepth_core.data.bag_reader import BagReader
from tests.core.evaluation.oracle import SPEC
from tests.core.evaluation.test_ros1_kitti2bag_eval import kitti2bag_bag  # noqa: F401  (the fixture)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "dynadepth_core", *args], capture_output=True, text=True, timeout=600)


def test_inspect_reads_kitti2bag_layout(kitti2bag_bag: Path) -> None:  # noqa: F811
    proc = _cli("inspect", str(kitti2bag_bag), "--topics", "kitti2bag")
    assert "reading with topic mapping 'kitti2bag'" in proc.stderr
    assert "10 Hz" in proc.stderr  # the low-rate IMU warning
    assert f"camera: {SPEC.frames} frames on /kitti/camera_color_left/image_raw" in proc.stdout
    assert "rig: T_cb from /tf_static" in proc.stdout
    # detected without --topics as well
    auto = _cli("inspect", str(kitti2bag_bag))
    assert "reading with topic mapping 'kitti2bag'" in auto.stderr


def test_replay_reads_kitti2bag_layout(kitti2bag_bag: Path, tmp_path: Path) -> None:  # noqa: F811
    out = tmp_path / "replayed"
    proc = _cli("replay", "--bag", str(kitti2bag_bag), "--out", str(out), "--checkpoint", "random",
                "--topics", "kitti2bag", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert "10 Hz" in proc.stderr
    with BagReader(out) as reader:
        counts = {topic: n for topic, (_, n) in reader.topics().items()}
    assert counts["/depth_node/depth"] == SPEC.frames
    assert counts["/depth_node/odometry"] == SPEC.frames
