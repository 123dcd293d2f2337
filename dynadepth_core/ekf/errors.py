"""Errors of :mod:`dynadepth_core.ekf`."""

from __future__ import annotations

from dynadepth_core.errors import InputError


class EkfError(InputError):
    """The filter cannot run on the inputs as given: wrong tensor shapes, batch sizes that do not
    match, non-finite values (NaN/inf) in a measurement, covariance or state, or a configuration
    value out of range.

    Derives from :class:`dynadepth_core.errors.InputError` (and so ``DynaDepthError``/``ValueError``).
    """


__all__ = ["EkfError"]
