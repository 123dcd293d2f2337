"""Errors of the estimator facade (:mod:`dynadepth_core.estimator`)."""

from __future__ import annotations

from dynadepth_core.errors import ConfigError, DynaDepthError, InputError


class EstimatorError(DynaDepthError):
    """The estimator could not run: no model, an unusable device or precision, a failed inference."""


class EstimatorConfigError(EstimatorError, ConfigError):
    """An :class:`~dynadepth_core.estimator.config.EstimatorConfig` value is invalid."""


class EstimatorInputError(EstimatorError, InputError):
    """An input handed to the estimator is malformed (wrong shape/dtype, non-finite intrinsics, ...)."""
