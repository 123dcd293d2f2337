"""Ground-truth camera motion, IMU velocity and gravity at frame times, from nav_msgs/Odometry.

The odometry is the pose of ``base_link`` in ``odom`` (gravity-aligned, z up) with its twist in
``base_link`` axes (nav_msgs/Odometry). With the rig (``T_base_camera``, ``T_base_imu``):

* camera pose ``T_odom_ck = T_odom_base(t_k) T_base_camera``; relative motions
  ``T_ck_ck1 = T_odom_ck^-1 T_odom_ck1`` (points of k+1 into k) and ``T_ck_ckm1`` likewise;
* IMU velocity in c_k axes (paper Eq. 5's ``v^{c_k}``):
  ``v_ck = R_base_camera^T (v_base + w_base x p_base_imu)`` (rigid-body velocity of the IMU point);
* gravity (pointing up, DESIGN.md section 4) in c_k axes: ``g_ck = R_odom_ck^T [0, 0, 9.80665]``.

Poses between odometry samples are interpolated (linear position, geodesic rotation), twists
linearly; query times outside the odometry or between samples more than ``max_gap_ns`` apart
give NaN.
"""

from __future__ import annotations

import numpy as np
import torch

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.geometry.so3 import so3_exp, so3_log


def interpolate_odometry(
    stamps_ns: np.ndarray,
    T_odom_base: np.ndarray,
    v_lin: np.ndarray,
    v_ang: np.ndarray,
    query_ns: np.ndarray,
    max_gap_ns: int = 250_000_000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose and twist at ``query_ns (Q,)``: ``T (Q, 4, 4)``, ``v_lin (Q, 3)``, ``v_ang (Q, 3)``, NaN if unknown.

    Inputs: stamps_ns (P,) sorted, T_odom_base (P, 4, 4), v_lin / v_ang (P, 3) in base axes.
    """
    q = np.asarray(query_ns, dtype=np.int64)
    n_q = q.size
    t_out = np.full((n_q, 4, 4), np.nan)
    vl_out = np.full((n_q, 3), np.nan)
    va_out = np.full((n_q, 3), np.nan)
    s = np.asarray(stamps_ns, dtype=np.int64)
    if s.size == 0 or n_q == 0:
        return t_out, vl_out, va_out
    hi = np.searchsorted(s, q, side="left")
    exact = (hi < s.size) & (s[np.minimum(hi, s.size - 1)] == q)
    lo = np.where(exact, hi, hi - 1)
    ok = (lo >= 0) & (hi < s.size)
    lo_c, hi_c = np.clip(lo, 0, s.size - 1), np.clip(hi, 0, s.size - 1)
    span = (s[hi_c] - s[lo_c]).astype(np.float64)
    ok &= exact | (span <= max_gap_ns)
    w = np.where(span > 0, (q - s[lo_c]) / np.where(span > 0, span, 1.0), 0.0)
    r0 = torch.from_numpy(T_odom_base[lo_c, :3, :3].copy())
    r1 = torch.from_numpy(T_odom_base[hi_c, :3, :3].copy())
    phi = so3_log(r0.transpose(-1, -2) @ r1) * torch.from_numpy(w)[:, None]
    rot = (r0 @ so3_exp(phi)).numpy()
    pos = T_odom_base[lo_c, :3, 3] * (1 - w)[:, None] + T_odom_base[hi_c, :3, 3] * w[:, None]
    t_out[ok] = np.eye(4)
    t_out[ok, :3, :3] = rot[ok]
    t_out[ok, :3, 3] = pos[ok]
    vl_out[ok] = (v_lin[lo_c] * (1 - w)[:, None] + v_lin[hi_c] * w[:, None])[ok]
    va_out[ok] = (v_ang[lo_c] * (1 - w)[:, None] + v_ang[hi_c] * w[:, None])[ok]
    return t_out, vl_out, va_out


def camera_motion_gt(
    T_odom_base_f: np.ndarray,
    v_lin_f: np.ndarray,
    v_ang_f: np.ndarray,
    T_base_camera: np.ndarray,
    T_base_imu: np.ndarray,
) -> dict[str, np.ndarray]:
    """Per-frame GT in camera terms from odometry at the frame times (F frames, NaN propagates).

    Returns ``T_odom_c (F, 4, 4)``, ``v_c (F, 3)`` IMU velocity in c axes [m/s], ``g_c (F, 3)``
    gravity (up) in c axes [m/s^2], ``speed (F,)`` |IMU velocity| [m/s].
    """
    t_odom_c = T_odom_base_f @ T_base_camera
    r_base_cam = T_base_camera[:3, :3]
    p_base_imu = T_base_imu[:3, 3]
    v_imu_base = v_lin_f + np.cross(v_ang_f, p_base_imu)
    v_c = v_imu_base @ r_base_cam  # R_base_cam^T v, row-wise
    g_w = np.array([0.0, 0.0, GRAVITY_M_S2])
    g_c = np.einsum("fji,j->fi", t_odom_c[:, :3, :3], g_w)  # R_odom_c^T g_w
    return {"T_odom_c": t_odom_c, "v_c": v_c, "g_c": g_c, "speed": np.linalg.norm(v_imu_base, axis=-1)}


def relative_pose(T_odom_a: np.ndarray, T_odom_b: np.ndarray) -> np.ndarray:
    """``T_ab = T_odom_a^-1 T_odom_b (..., 4, 4)`` (points of b into a), NaN propagates."""
    r_t = np.swapaxes(T_odom_a[..., :3, :3], -1, -2)
    out = np.zeros(np.broadcast_shapes(T_odom_a.shape, T_odom_b.shape))
    out[..., :3, :3] = r_t @ T_odom_b[..., :3, :3]
    out[..., :3, 3] = (r_t @ (T_odom_b[..., :3, 3] - T_odom_a[..., :3, 3])[..., None])[..., 0]
    out[..., 3, 3] = 1.0
    return out
