"""Shared fixtures: an isolated DDS environment per test process, and the repository root."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)


def ros_domain_id() -> int:
    """A ROS_DOMAIN_ID private to this test process (pytest-xdist workers differ too)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(worker[2:]) if worker[2:].isdigit() else 0
    # Workers of one run share the parent pid: an even base per run plus the worker index never collide.
    return 20 + (os.getppid() % 40) * 2 + index % 2


def make_ros_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a subprocess that talks DDS on localhost only, in its own domain."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(ros_domain_id())
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    prefix = env.get("AMENT_PREFIX_PATH", "")
    if str(VENV) not in prefix.split(":"):
        env["AMENT_PREFIX_PATH"] = f"{VENV}:{prefix}" if prefix else str(VENV)
    env["PYTHONUNBUFFERED"] = "1"
    if extra:
        env.update(extra)
    return env


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread_per_worker() -> None:
    """Two xdist workers on two cores: more torch threads only oversubscribe (tiny bmm calls slow 50x)."""
    import torch

    torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _keep_one_torch_thread() -> Iterator[None]:
    """A test that builds a DepthNode (its ``threads`` parameter sets torch's threads process-wide) must not
    leave the worker with more threads than its share of the cores."""
    yield
    import torch

    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)


@pytest.fixture(scope="session", autouse=True)
def _isolated_dds() -> None:
    """In-process rclpy use in tests gets the same isolation as subprocesses."""
    os.environ.update({k: v for k, v in make_ros_env().items() if k.startswith(("ROS_", "RMW_", "AMENT"))})


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment dict for DDS subprocesses (own domain, localhost discovery)."""
    return make_ros_env()


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root."""
    return REPO
