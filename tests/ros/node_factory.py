"""In-process DepthNodes for tests: each with its own rclpy context, destroyed at the end."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import rclpy


@contextmanager
def depth_node_factory(base_params: list[str]) -> Iterator[Callable[..., Any]]:
    """Yields ``make(*params, inference_thread=False)``: a DepthNode with ``base_params`` + ``params``
    (``name:=value``). Without the inference thread the test drives it with ``work_once()``."""
    made: list[tuple[Any, rclpy.Context]] = []

    def make(*params: str, inference_thread: bool = False) -> Any:
        from dynadepth_ros.depth_node import DepthNode

        context = rclpy.Context()
        args = ["--ros-args"] + [x for p in (*base_params, *params) for x in ("-p", p)]
        rclpy.init(args=args, context=context)
        node = DepthNode(context=context, inference_thread=inference_thread)
        made.append((node, context))
        return node

    try:
        yield make
    finally:
        for node, context in made:
            node.destroy_node()
            rclpy.shutdown(context=context)
