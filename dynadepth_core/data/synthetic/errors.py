"""Errors of :mod:`dynadepth_core.data.synthetic` (the synthetic world and drive writer)."""

from __future__ import annotations

from dynadepth_core.errors import DynaDepthError


class SynthError(DynaDepthError, ValueError):
    """A synthetic drive cannot be generated: bad option value, bad rig YAML, existing output."""
