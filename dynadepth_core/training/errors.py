"""Errors of dynadepth_core.training."""

from __future__ import annotations

from dynadepth_core.errors import ConfigError, DynaDepthError


class TrainingError(DynaDepthError, RuntimeError):
    """Training cannot go on (no usable samples, repeated non-finite losses, bad run directory)."""


class TrainConfigError(ConfigError):
    """A training configuration file or value is invalid (unknown key, wrong type, out of range)."""


class CheckpointError(DynaDepthError, ValueError):
    """A checkpoint is missing, unreadable, of another format, or does not match the expected model."""
