"""Base error of dynadepth_core; each subpackage derives its own errors from it.

The CLI prints a :class:`DynaDepthError` as one line (no traceback unless ``--debug``), so the
message must say what was wrong and how to fix it.
"""


class DynaDepthError(Exception):
    """Base class of every error raised on purpose by dynadepth_core."""


class ConfigError(DynaDepthError, ValueError):
    """A configuration file or value is invalid (unknown key, wrong type, out of range)."""


class InputError(DynaDepthError, ValueError):
    """An input (tensor, file, message) is malformed: wrong shape, NaN, unsorted stamps, ..."""
