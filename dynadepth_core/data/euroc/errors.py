"""Errors of the EuRoC/ASL converter."""

from dynadepth_core.errors import DynaDepthError


class EurocError(DynaDepthError):
    """An ASL folder (EuRoC, TUM-VI) is missing, incomplete or malformed."""
