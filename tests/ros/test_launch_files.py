"""launch/depth_node.launch.py and config/dynadepth.rviz: what they name exists and is installed.

Where ROS 2's ``launch``/``launch_ros`` import (a full ROS install) the launch description is built;
with the PyPI wheels (no launch) the file is compiled and its arguments, remappings, executable and
files are checked statically (the PyPI package called ``launch`` is unrelated and never installed).
"""

from __future__ import annotations

import ast
import importlib.util
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from dynadepth_ros.params import SPECS
from dynadepth_ros.pipeline import NODE_OUTPUT_TOPICS
from tests.conftest import REPO

LAUNCH = REPO / "launch" / "depth_node.launch.py"
RVIZ = REPO / "config" / "dynadepth.rviz"
ARGUMENTS = {"params_file", "image", "camera_info", "imu", "use_sim_time", "rviz"}


def _ros_launch_available() -> bool:
    try:
        import launch_ros  # noqa: F401

        import launch
    except ImportError:
        return False
    return hasattr(launch, "LaunchDescription")


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == name]


def _kw(call: ast.Call, key: str) -> Any:
    return next(k.value for k in call.keywords if k.arg == key)


def test_launch_file_compiles_and_names_installed_executables_and_existing_files() -> None:
    source = LAUNCH.read_text()
    tree = ast.parse(compile(source, str(LAUNCH), "exec", ast.PyCF_ONLY_AST))
    declared = {ast.literal_eval(c.args[0]) for c in _calls(tree, "DeclareLaunchArgument")}
    assert declared == ARGUMENTS
    nodes = {ast.literal_eval(_kw(c, "executable")): c for c in _calls(tree, "Node")}
    setup = (REPO / "setup.py").read_text()
    assert re.search(r'"depth_node = dynadepth_ros\.depth_node:main"', setup)  # the console script it runs
    node = nodes["depth_node"]
    assert ast.unparse(_kw(node, "package")) == "PACKAGE" and 'PACKAGE = "dynadepth_ros"' in source
    remapped = {ast.literal_eval(t.elts[0]) for t in _kw(node, "remappings").elts}
    node_src = (REPO / "dynadepth_ros" / "depth_node.py").read_text()
    subscribed = set(re.findall(r'create_subscription\(\s*\w+, "([a-z_/]+)"', node_src))
    assert remapped == {"image", "camera_info", "imu"} and remapped <= subscribed | {"image"}
    assert "use_sim_time" in ast.unparse(_kw(node, "parameters"))
    # every file it joins under the package share dir exists in the tree and is installed by setup.py
    joined = re.findall(r'os\.path\.join\(share, "config", "([^"]+)"\)', source)
    assert set(joined) == {"depth_node.yaml", "dynadepth.rviz"}
    for name in joined:
        assert (REPO / "config" / name).is_file()
    assert 'glob("config/*.yaml")' in setup and 'glob("config/*.rviz")' in setup
    assert '(f"share/{PACKAGE}/launch", glob("launch/*.launch.py"))' in setup
    assert "rviz2" in nodes


@pytest.mark.skipif(not _ros_launch_available(), reason="ROS 2 launch/launch_ros not importable (PyPI wheels)")
def test_launch_description_builds(monkeypatch: pytest.MonkeyPatch) -> None:  # pragma: no cover - full ROS only
    import ament_index_python.packages as index

    monkeypatch.setattr(index, "get_package_share_directory", lambda _pkg: str(REPO))
    spec = importlib.util.spec_from_file_location("depth_node_launch", LAUNCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    names = {a.name for a in description.get_launch_arguments()}
    assert names == ARGUMENTS


def test_rviz_config_shows_the_node_outputs_in_the_odom_frame() -> None:
    data = yaml.safe_load(RVIZ.read_text())
    manager = data["Visualization Manager"]
    topics = {d["Topic"]["Value"]: d["Class"] for d in manager["Displays"] if "Topic" in d}
    assert topics == {
        "/depth_node/depth": "rviz_default_plugins/Image",
        "/depth_node/depth/colored": "rviz_default_plugins/Image",
        "/depth_node/points": "rviz_default_plugins/PointCloud2",
        "/depth_node/odometry": "rviz_default_plugins/Odometry",
    }
    assert {"/depth_node/depth", "/depth_node/odometry"} <= set(NODE_OUTPUT_TOPICS)
    assert manager["Global Options"]["Fixed Frame"] == SPECS["odom_frame"].default


def test_launch_and_rviz_are_in_the_colcon_install(tmp_path: Path) -> None:
    """setup.py's data_files glob finds the files (what colcon installs under share/dynadepth_ros)."""
    import glob
    import os

    cwd = os.getcwd()
    os.chdir(REPO)
    try:
        assert glob.glob("launch/*.launch.py") == ["launch/depth_node.launch.py"]
        assert glob.glob("config/*.rviz") == ["config/dynadepth.rviz"]
    finally:
        os.chdir(cwd)
