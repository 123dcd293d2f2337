"""Chaining fused frame-to-frame motion into REP 105 odometry with first-order covariance.

Frames: ``odom`` (gravity-aligned at start when a gravity estimate exists, REP 103 axes: z up),
``base_link`` = the IMU frame ``b`` (the extrinsics ``T_cb`` say where the camera is on it).
Relative motion arrives in camera axes (``T_ck_ck1``) and is moved to the body:
``T_bk_bk1 = T_bc T_ck_ck1 T_cb``.

Perturbation conventions (documented in docs/ESTIMATOR.md):
  relative pose   ``R = R_hat Exp(dtheta)`` (right), ``p = p_hat + dp``, both in the "from" frame;
  odometry pose   ``R = Exp(dphi) R_hat`` (left), ``p = p_hat + dp``, both in ``odom`` axes, which
  is what a nav_msgs/Odometry pose covariance in [x y z roll pitch yaw] (small angles) means.
Compounding ``T_o_k1 = T_o_k T_k_k1`` to first order (Barfoot, "State Estimation for Robotics",
Sec. 7.3.3, here in our left/right mix):
  dphi_k1 = dphi_k + R_o_k1 dtheta
  dp_k1   = dp_k - [R_o_k p_k_k1]x dphi_k + R_o_k dp
with the previous pose and the new relative motion assumed uncorrelated (the filter is re-started
from the measurement each frame; the cross term is dropped, a documented approximation).
"""

from __future__ import annotations

import numpy as np

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.geometry.so3_np import skew, so3_log, transform_inverse


def relative_to_body(T_ck_ck1: np.ndarray, cov_ck_ck1: np.ndarray, T_cb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame relative motion (4, 4) + cov (6, 6) [rot, trans] -> body-frame ``T_bk_bk1`` + cov.

    ``R_b = R_bc R_c R_cb`` so ``dtheta_b = R_bc dtheta_c``; ``p_b = R_bc (R_c p_cb + p_c) + p_bc`` so
    ``dp_b = -R_bc R_c [p_cb]x dtheta_c + R_bc dp_c``.
    """
    T_bc = transform_inverse(T_cb)
    T_bk_bk1 = T_bc @ T_ck_ck1 @ T_cb
    R_bc = T_bc[:3, :3]
    J = np.zeros((6, 6))
    J[:3, :3] = R_bc
    J[3:, :3] = -R_bc @ T_ck_ck1[:3, :3] @ skew(T_cb[:3, 3])
    J[3:, 3:] = R_bc
    return T_bk_bk1, J @ cov_ck_ck1 @ J.T


def gravity_aligned_rotation(g_b: np.ndarray) -> np.ndarray:
    """R_ob (3, 3) with yaw 0 rotating the body's up vector ``g_b`` (gravity pointing up, in b) to +z.

    Uses the shortest rotation taking ``g_b/|g_b|`` onto ``e_z`` (Rodrigues), which leaves yaw
    unobservable and as close to the body heading as possible.
    """
    n = np.linalg.norm(g_b)
    if not np.isfinite(n) or n < 0.5 * GRAVITY_M_S2:
        return np.eye(3)
    u = g_b / n
    ez = np.array([0.0, 0.0, 1.0])
    axis = np.cross(u, ez)
    s, c = np.linalg.norm(axis), float(u @ ez)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    K = skew(axis / s)
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


class OdometryChain:
    """Accumulates ``T_odom_base`` and its covariance from body-frame relative motions."""

    def __init__(self, initial_cov: float = 1e-12) -> None:
        self.initial_cov = float(initial_cov)
        self.T_odom_base = np.eye(4)
        self.cov_pose = np.eye(6) * self.initial_cov
        self.started = False

    def start(self, R_odom_base: np.ndarray | None = None) -> None:
        """(Re)start at the origin, optionally with an initial orientation (gravity alignment)."""
        self.T_odom_base = np.eye(4)
        if R_odom_base is not None:
            self.T_odom_base[:3, :3] = R_odom_base
        self.cov_pose = np.eye(6) * self.initial_cov
        self.started = True

    def step(self, T_bk_bk1: np.ndarray, cov_bk_bk1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Compound one relative motion (4, 4) with covariance (6, 6) [rot, trans]; returns the new pose, cov."""
        R_ok = self.T_odom_base[:3, :3]
        T_new = self.T_odom_base @ T_bk_bk1
        J_prev = np.eye(6)
        J_prev[3:, :3] = -skew(R_ok @ T_bk_bk1[:3, 3])
        J_rel = np.zeros((6, 6))
        J_rel[:3, :3] = T_new[:3, :3]
        J_rel[3:, 3:] = R_ok
        cov = J_prev @ self.cov_pose @ J_prev.T + J_rel @ cov_bk_bk1 @ J_rel.T
        # Re-orthonormalise R (accumulated round-off over hours of driving) and symmetrise cov.
        u, _, vt = np.linalg.svd(T_new[:3, :3])
        T_new[:3, :3] = u @ vt
        self.T_odom_base = T_new
        self.cov_pose = 0.5 * (cov + cov.T)
        return self.T_odom_base.copy(), self.cov_pose.copy()


def twist_from_relative(T_bk_bk1: np.ndarray, cov_bk_bk1: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean body twist ``[omega, v]`` (6,) in b_k1 axes over the interval, and its covariance.

    ``omega = Log(R_b)/dt``; ``v = R_b^T p_b / dt`` (the displacement re-expressed in b_k+1 axes, the
    child frame of nav_msgs/Odometry). First order: small rotation over a frame, so ``J ~ blockdiag(I,
    R_b^T)/dt`` (the rotation-vs-log Jacobian is ~I at frame rate).
    """
    R_b = T_bk_bk1[:3, :3]
    twist = np.concatenate([so3_log(R_b), R_b.T @ T_bk_bk1[:3, 3]]) / dt_s
    J = np.zeros((6, 6))
    J[:3, :3] = np.eye(3) / dt_s
    J[3:, 3:] = R_b.T / dt_s
    cov = J @ cov_bk_bk1 @ J.T
    return twist, 0.5 * (cov + cov.T)
