"""Keep what an in-process node publishes (shared by tests/ros and tests/reliability)."""

from __future__ import annotations

from typing import Any


class Captured:
    """Replaces a publisher's publish() to keep what the node sends."""

    def __init__(self, pub: Any) -> None:
        self.messages: list[Any] = []
        pub.publish = self.messages.append
