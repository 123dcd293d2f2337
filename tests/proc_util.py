"""Helpers for tests that run executables: collect output in a thread, wait for a line.

The collector is the package's own (:mod:`dynadepth_ros.proc_output`), shared with the demo and the
benchmarks.
"""

from __future__ import annotations

from dynadepth_ros.proc_output import OutputCollector

__all__ = ["OutputCollector"]
