"""A DDS domain per xdist worker that no other test module of the suite uses.

tests/conftest.py derives ROS_DOMAIN_ID 20..99 from the process id, so two workers can (rarely)
share a domain; the DDS tests here record whole topics (/diagnostics, /clock) and would then see
the other worker's nodes. Domains 110 + worker index are outside that range (Fast DDS accepts
domain ids up to 232).
"""

from __future__ import annotations

import os

from tests.conftest import make_ros_env


def private_domain_id() -> int:
    """110 + the xdist worker index (110 without xdist)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(worker[2:]) if worker[2:].isdigit() else 0
    return 110 + index % 120


def private_ros_env() -> dict[str, str]:
    """make_ros_env() with the private domain."""
    return make_ros_env({"ROS_DOMAIN_ID": str(private_domain_id())})
