"""Errors of the ROS layer; they derive from :class:`dynadepth_core.errors.DynaDepthError`."""

from __future__ import annotations

from dynadepth_core.errors import ConfigError, DynaDepthError, InputError


class RosLayerError(DynaDepthError):
    """Base of the errors raised on purpose by :mod:`dynadepth_ros`."""


class ConversionError(RosLayerError, InputError):
    """A ROS message cannot be converted: unsupported encoding, inconsistent step/size, NaN, ..."""


class ParameterError(RosLayerError, ConfigError):
    """A node parameter has an invalid value (wrong length, out of range, unknown choice)."""


class BagToolError(RosLayerError):
    """The bag player or recorder cannot do what was asked (missing bag, unknown topic type, ...)."""
