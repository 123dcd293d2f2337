"""Errors of :mod:`dynadepth_core.data` (bags, conversions, datasets, rigs).

Every message names the file / topic / value that was wrong and says how to fix it; the CLI prints
them as one line (exit status 2).
"""

from __future__ import annotations

from dynadepth_core.errors import DynaDepthError


class BagError(DynaDepthError):
    """A bag cannot be written or read: missing path, missing metadata, unknown topic, bad message."""


class ConvertError(BagError, ValueError):
    """A ROS message cannot be converted to arrays (unsupported encoding, wrong size, bad step)."""


class RigError(BagError):
    """Sensor extrinsics are missing or malformed (no /tf_static path, bad rig YAML)."""


class DatasetError(BagError):
    """A :class:`~dynadepth_core.data.dataset.BagDataset` cannot be built (no usable triplet, ...)."""
