"""Errors of :mod:`dynadepth_core.imu`."""

from __future__ import annotations

from dynadepth_core.errors import DynaDepthError, InputError


class ImuError(InputError):
    """IMU samples cannot be used as given: unsorted stamps, NaN values, no coverage of the
    requested interval, wrong shapes, or an unknown integration scheme.

    Derives from :class:`dynadepth_core.errors.InputError` (and so ``DynaDepthError``/``ValueError``).
    """


__all__ = ["DynaDepthError", "ImuError"]
