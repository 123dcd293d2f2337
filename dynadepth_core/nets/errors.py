"""Errors of dynadepth_core.nets."""

from __future__ import annotations

from dynadepth_core.errors import DynaDepthError


class NetError(DynaDepthError, ValueError):
    """A network was built or called with invalid settings or tensor shapes."""
