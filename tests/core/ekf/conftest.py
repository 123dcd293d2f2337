"""EKF tests run torch single-threaded: the filter's batched 18x18 products are tiny, and with
pytest-xdist workers sharing 2 cores, intra-op threads of small ``bmm`` calls oversubscribe the CPU
(measured: 100 recursive steps, B=4, took 49 s wall with 2 threads under load vs 0.7 s with 1)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(autouse=True, scope="package")
def _single_thread_torch() -> Iterator[None]:
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
