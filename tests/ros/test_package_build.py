"""The ament_python package builds with colcon and its depth_node runs as `ros2 run` would run it."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO, make_ros_env
from tests.proc_util import OutputCollector

COPY_IGNORE = shutil.ignore_patterns(
    ".venv", ".git", "build", "install", "log", "out", "runs", "__pycache__", "*.egg-info", ".*cache"
)


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`colcon build` of a copy of the repository; returns the install dir."""
    ws = tmp_path_factory.mktemp("ws")
    shutil.copytree(REPO, ws / "src" / "dynadepth_ros", ignore=COPY_IGNORE)
    colcon = Path(sys.executable).parent / "colcon"
    env = make_ros_env()
    proc = subprocess.run(
        [str(colcon), "build", "--base-paths", "src"], cwd=ws, env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return ws / "install"


def _installed_env(install: Path) -> dict[str, str]:
    """What `source install/setup.bash` sets for this package (prefix and Python path)."""
    prefix = install / "dynadepth_ros"
    site = next((prefix / "lib").glob("python3*/site-packages"))
    env = make_ros_env()
    env["AMENT_PREFIX_PATH"] = f"{prefix}:{env['AMENT_PREFIX_PATH']}"
    env["PYTHONPATH"] = f"{site}:{env.get('PYTHONPATH', '')}"
    return env


def test_colcon_build_installs_executable(colcon_install: Path) -> None:
    exe = colcon_install / "dynadepth_ros" / "lib" / "dynadepth_ros" / "depth_node"
    assert exe.is_file() and os.access(exe, os.X_OK)
    share = colcon_install / "dynadepth_ros" / "share" / "dynadepth_ros"
    assert (share / "package.xml").is_file()
    assert (share / "config" / "depth_node.yaml").is_file()
    assert (share / "config" / "dynadepth.rviz").is_file()
    assert (share / "launch" / "depth_node.launch.py").is_file()
    assert (share / "config" / "mappings" / "euroc.yaml").is_file()


def test_package_prefix_resolves(colcon_install: Path) -> None:
    env = _installed_env(colcon_install)
    code = "from ament_index_python import get_package_prefix; print(get_package_prefix('dynadepth_ros'))"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()) == colcon_install / "dynadepth_ros"


def test_installed_depth_node_runs_and_stops_on_sigint(colcon_install: Path, tmp_path: Path) -> None:
    """What `ros2 run dynadepth_ros depth_node --ros-args --params-file ...` does."""
    env = _installed_env(colcon_install)
    exe = colcon_install / "dynadepth_ros" / "lib" / "dynadepth_ros" / "depth_node"
    params = colcon_install / "dynadepth_ros" / "share" / "dynadepth_ros" / "config" / "depth_node.yaml"
    proc = subprocess.Popen(
        [str(exe), "--ros-args", "--params-file", str(params)],
        env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    out = OutputCollector(proc)
    started = out.wait_for("depth_node started", timeout=240)
    proc.send_signal(signal.SIGINT)
    code = out.finish(timeout=60)
    assert started, out.text()
    assert code == 0, out.text()
    if (REPO / "dynadepth_core" / "models" / "dynadepth_default.pt").is_file():
        # the installed package carries the shipped model and the node runs it (not the random fallback)
        assert "model=random" not in out.text(), out.text()
        assert "dynadepth_default.pt" in out.text().split("depth_node started", 1)[1], out.text()
