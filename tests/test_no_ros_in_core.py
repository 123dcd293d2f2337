"""dynadepth_core must import no ROS module (DESIGN.md section 3)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

from tests.conftest import REPO

SCRIPT = textwrap.dedent(
    """
    import importlib, pkgutil, sys

    BLOCKED = ("rclpy", "sensor_msgs", "nav_msgs", "geometry_msgs", "std_msgs", "diagnostic_msgs",
               "rosgraph_msgs", "builtin_interfaces", "tf2_ros", "rosidl_runtime_py")

    class Blocker:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"ROS module {name} imported from dynadepth_core")
            return None

    sys.meta_path.insert(0, Blocker())
    import dynadepth_core
    names = [m.name for m in pkgutil.walk_packages(dynadepth_core.__path__, "dynadepth_core.")]
    names = [n for n in names if not n.endswith("__main__")]
    for name in names:
        importlib.import_module(name)
    print(len(names))
    """
)


def test_core_imports_without_ros() -> None:
    proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout.strip().splitlines()[-1]) >= 10


def test_blocker_really_blocks() -> None:
    """The check above could fail: importing rclpy under the blocker raises."""
    script = SCRIPT.replace("import dynadepth_core", "import rclpy  # noqa")
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "ROS module rclpy imported" in proc.stderr
