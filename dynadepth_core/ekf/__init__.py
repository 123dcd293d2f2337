"""Camera-centric error-state EKF of DynaDepth (paper Sec. 3.2; docs/EKF.md).

``fuse_interval`` fuses one (batched) frame interval of IMU samples with a pose-network
measurement (training, per pair); ``RecursiveEkf`` carries velocity, gravity, biases and their
covariance from interval to interval. The filter is written once (``fusion._filter_core``) against
the array back ends of :mod:`.ops`: torch for training (batched, differentiable), float64 numpy for
the node's per-frame step (``run_filter_numpy``, ~1 ms).
"""

from dynadepth_core.ekf.config import ORIGINAL_NOISE, STATE_DIM, EkfConfig, initial_covariance
from dynadepth_core.ekf.errors import EkfError
from dynadepth_core.ekf.fusion import (
    FusionResult,
    VelocityAiding,
    carry_covariance,
    fuse_interval,
    run_filter,
    run_filter_numpy,
)
from dynadepth_core.ekf.recursive import CarriedState, RecursiveEkf, carry_state

__all__ = [
    "ORIGINAL_NOISE",
    "STATE_DIM",
    "CarriedState",
    "EkfConfig",
    "EkfError",
    "FusionResult",
    "RecursiveEkf",
    "VelocityAiding",
    "carry_covariance",
    "carry_state",
    "fuse_interval",
    "initial_covariance",
    "run_filter",
    "run_filter_numpy",
]
