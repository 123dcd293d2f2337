"""Losses of DynaDepth: photometric (SSIM + L1, min reprojection, auto-mask), smoothness, and the
IMU photometric, cross-sensor consistency and velocity/gravity terms (paper Eq. 6-8)."""

from dynadepth_core.losses.dynadepth import (
    GRAVITY_NORM_VG,
    LossWeights,
    consistency_term,
    geometry_consistency,
    photometric_term,
    total_loss,
    vg_loss,
)
from dynadepth_core.losses.errors import LossError
from dynadepth_core.losses.photometric import masked_mean, min_reprojection, photometric_error, ssim_dissimilarity
from dynadepth_core.losses.smoothness import edge_aware_smoothness

__all__ = [
    "GRAVITY_NORM_VG",
    "LossError",
    "LossWeights",
    "consistency_term",
    "edge_aware_smoothness",
    "geometry_consistency",
    "masked_mean",
    "min_reprojection",
    "photometric_error",
    "photometric_term",
    "ssim_dissimilarity",
    "total_loss",
    "vg_loss",
]
