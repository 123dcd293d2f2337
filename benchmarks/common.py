"""Shared helpers of the benchmark scripts (their JSON goes through ``dynadepth_core.files.write_json_atomic``)."""

from __future__ import annotations

import time
from collections.abc import Callable

import torch


def call_times(fn: Callable[[], object], repeats: int, device: str | torch.device = "cpu",
               warmup: bool = False) -> list[float]:
    """Wall seconds of each of ``repeats`` calls of ``fn``; CUDA work is synchronised around every call.

    ``warmup``: one untimed call first (lazy initialisation, oneDNN primitive creation).
    """
    cuda = torch.device(device).type == "cuda"
    if warmup:
        fn()
    times = []
    for _ in range(repeats):
        if cuda:
            torch.cuda.synchronize()
        t = time.perf_counter()
        fn()
        if cuda:
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return times
