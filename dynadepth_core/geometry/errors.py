"""Errors of :mod:`dynadepth_core.geometry`."""

from __future__ import annotations

from dynadepth_core.errors import InputError


class GeometryError(InputError):
    """A geometric input is malformed: wrong tensor shape, non-positive focal length, bad image size.

    Derives from :class:`dynadepth_core.errors.InputError`, the error ``so3.py`` raises for shapes,
    so callers can catch either.
    """


__all__ = ["GeometryError"]
