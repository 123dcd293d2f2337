"""Fixtures of the reliability tests."""

from tests.reliability.node_util import make_node  # noqa: F401 (pytest fixture)
