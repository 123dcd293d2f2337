"""Errors of the KITTI raw converter."""

from dynadepth_core.errors import DynaDepthError


class KittiError(DynaDepthError):
    """A KITTI raw drive or calibration directory is missing, incomplete or malformed."""
