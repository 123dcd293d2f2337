"""Errors of :mod:`dynadepth_core.evaluation` (printed by the CLI as one line, exit status 2)."""

from __future__ import annotations

from dynadepth_core.errors import DynaDepthError


class EvaluationError(DynaDepthError):
    """An evaluation input is unusable: no ground truth, mismatched shapes, too few frames, ..."""
