"""Errors of dynadepth_core.losses."""

from __future__ import annotations

from dynadepth_core.errors import DynaDepthError


class LossError(DynaDepthError, ValueError):
    """A loss was called with tensors of incompatible shapes or invalid weights."""
