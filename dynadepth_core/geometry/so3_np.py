"""The numpy SO(3)/SE(3) helpers (float64, single rotations or batches ``(..., 3, 3)``).

The torch set with Jacobians and gradients is :mod:`dynadepth_core.geometry.so3`; this is its numpy
twin for message conversion and bookkeeping (no torch import, no autograd), tested against it
(``tests/core/geometry/test_so3_np.py``). Quaternions are ``[x, y, z, w]`` (ROS order), Hamilton
convention, ``R = quat_to_matrix(q)`` maps vectors of the rotated frame into the reference frame.
"""

from __future__ import annotations

import numpy as np

__all__ = ["matrix_to_quat", "quat_to_matrix", "skew", "so3_exp", "so3_log", "transform_inverse"]


def skew(v: np.ndarray) -> np.ndarray:
    """``v (..., 3)`` -> the cross-product matrix ``(..., 3, 3)`` (``skew(a) @ b = a x b``)."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation vector ``phi (..., 3)`` [rad] -> rotation matrix ``(..., 3, 3)`` (Rodrigues)."""
    phi = np.asarray(phi, dtype=np.float64)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = skew(phi)
    small = theta < 1e-8
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    return np.eye(3) + a * K + b * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(..., 3, 3)`` -> rotation vector ``(..., 3)`` [rad], via the quaternion (stable near pi)."""
    q = matrix_to_quat(R)
    v, w = q[..., :3], q[..., 3]
    n = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(n, w)
    scale = np.where(n < 1e-12, 2.0 / np.where(np.abs(w) < 1e-300, 1.0, w), angle / np.where(n < 1e-12, 1.0, n))
    return v * scale[..., None]


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Quaternion ``[x, y, z, w] (..., 4)`` (normalised here) -> rotation matrix ``(..., 3, 3)``."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(..., 3, 3)`` -> unit quaternion ``[x, y, z, w] (..., 4)`` with ``w >= 0``.

    Shepperd's method: divide by the largest of (w, x, y, z) for accuracy near 180 degrees.
    """
    m = np.asarray(R, dtype=np.float64)
    batch = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    for i, r in enumerate(m):
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        k = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + tr)
            q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            q = [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 - r[0, 0] + r[1, 1] - r[2, 2])
            q = [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 - r[0, 0] - r[1, 1] + r[2, 2])
            q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s]
        qa = np.asarray(q) / np.linalg.norm(q)
        out[i] = qa if qa[3] >= 0 else -qa
    return out.reshape(*batch, 4)


def transform_inverse(T_ab: np.ndarray) -> np.ndarray:
    """``T_ab (..., 4, 4)`` -> ``T_ba`` (rigid inverse: ``R^T``, ``-R^T p``)."""
    T = np.asarray(T_ab, dtype=np.float64)
    out = np.zeros_like(T)
    R_t = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = R_t
    out[..., :3, 3] = -(R_t @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out
