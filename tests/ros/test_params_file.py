"""The node reads `--ros-args --params-file config/depth_node.yaml`."""

from __future__ import annotations

from pathlib import Path

import rclpy
import yaml

from tests.conftest import REPO


def test_params_file_is_read(tmp_path: Path) -> None:
    from dynadepth_ros.depth_node import DepthNode

    data = yaml.safe_load((REPO / "config" / "depth_node.yaml").read_text())
    data["depth_node"]["ros__parameters"]["odom_frame"] = "my_odom"
    params = tmp_path / "p.yaml"
    params.write_text(yaml.safe_dump(data))
    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "--params-file", str(params)], context=context)
    try:
        node = DepthNode(context=context) if "context" in DepthNode.__init__.__code__.co_varnames else None
        if node is None:
            raise AssertionError("DepthNode must accept a context= keyword for in-process tests")
        assert node.get_parameter("odom_frame").value == "my_odom"
        assert node.get_parameter("base_frame").value == "base_link"
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
