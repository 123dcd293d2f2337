"""An oracle stand-in for the Estimator: ground-truth depth and motion for the toy bag (tests only)."""

from __future__ import annotations

import numpy as np

from dynadepth_core.data.toy_bag import T_BASE_CAMERA, ToyBagSpec, toy_depth, toy_K, toy_pose
from dynadepth_core.estimator.types import EstimatorFlags, EstimatorResult

SPEC = ToyBagSpec(frames=6, width=64, height=32)
# a lidar 0.3 m above and 0.2 m behind the camera's origin in base_link, axes x forward, z up
T_BASE_VELO = np.array([[1.0, 0, 0, 0.6], [0, 1.0, 0, 0.0], [0, 0, 1.0, 1.95], [0, 0, 0, 1.0]])


def toy_scan(spec: ToyBagSpec) -> np.ndarray:
    """The toy depth back-projected from its pixel centres into the lidar frame (T_BASE_VELO), (N, 3)."""
    depth = toy_depth(spec)
    v, u = np.nonzero(np.isfinite(depth))
    rays = np.linalg.inv(toy_K(spec.width, spec.height)) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
    x_cam = (rays * depth[v, u]).T
    t_velo_cam = np.linalg.inv(T_BASE_VELO) @ T_BASE_CAMERA
    return x_cam @ t_velo_cam[:3, :3].T + t_velo_cam[:3, 3]


def _gt_motion(t0_ns: int, t1_ns: int) -> np.ndarray:
    poses, _ = toy_pose(SPEC, np.array([(t0_ns - SPEC.t0_ns) * 1e-9, (t1_ns - SPEC.t0_ns) * 1e-9]))
    t_w_c = poses @ T_BASE_CAMERA
    return np.linalg.inv(t_w_c[0]) @ t_w_c[1]


class OracleEstimator:
    """Depth = ground truth; fused = ground-truth motion; vision = 0.1 m off along x; IMU missing once."""

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale
        self.prev: int | None = None
        self.count = 0

    inference_info: dict[str, object] = {}  # no networks

    def feed_imu(self, stamp_ns: int, gyro: np.ndarray, accel: np.ndarray) -> None:
        assert gyro.shape == (3,) and accel.shape == (3,)

    def has_ready_frame(self) -> bool:
        return False

    def poll(self) -> list[EstimatorResult]:
        return []

    def flush(self) -> list[EstimatorResult]:
        return []

    def feed_image(self, stamp_ns: int, image: np.ndarray, K: object) -> list[EstimatorResult]:
        K = np.asarray(getattr(K, "K", K))  # a CameraCalibration (eval passes the bag's) or a K matrix
        assert image.shape == (SPEC.height, SPEC.width, 3) and K.shape == (3, 3)
        flags = EstimatorFlags(first_frame=self.prev is None)
        motion = np.eye(4) if self.prev is None else _gt_motion(self.prev, stamp_ns)
        vision = motion.copy()
        vision[0, 3] += 0.1
        imu = np.full((4, 4), np.nan) if self.count == 2 else motion
        cov = np.diag([1e-4] * 3 + [1e-2] * 3)
        result = EstimatorResult(
            stamp_ns=stamp_ns, depth=np.nan_to_num(toy_depth(SPEC), nan=5.0) * self.scale, K=K, T_ck_ck1=motion,
            cov_ck_ck1=cov, T_odom_base=np.eye(4), cov_pose=np.eye(6) * (1.0 + self.count), twist=np.zeros(6),
            cov_twist=np.eye(6),
            flags=flags, T_ck_ck1_vision=vision, cov_ck_ck1_vision=cov, T_ck_ck1_imu=imu,
            T_ck_ck1_dead_reckoning=imu,
        )
        self.prev = stamp_ns
        self.count += 1
        return [result]
