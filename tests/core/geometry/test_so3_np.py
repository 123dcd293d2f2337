"""The numpy SO(3) helpers agree with the torch set (geometry/so3.py)."""

from __future__ import annotations

import numpy as np
import torch

from dynadepth_core.geometry import so3, so3_np


def test_numpy_helpers_match_torch_and_round_trip() -> None:
    rng = np.random.default_rng(0)
    phi = rng.normal(size=(50, 3)) * np.array([[0.1], [1.0], [3.0], [1e-9], [3.14159]] * 10)
    R = so3_np.so3_exp(phi)
    np.testing.assert_allclose(R, so3.so3_exp(torch.from_numpy(phi)).numpy(), atol=1e-12)
    np.testing.assert_allclose(so3_np.so3_log(R), so3.so3_log(torch.from_numpy(R)).numpy(), atol=1e-7)
    q = so3_np.matrix_to_quat(R)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(so3_np.quat_to_matrix(q), R, atol=1e-12)
    q_t = so3.matrix_to_quat(torch.from_numpy(R)).numpy()
    np.testing.assert_allclose(np.abs(np.sum(q * q_t, axis=1)), 1.0, atol=1e-12)  # same rotation (sign free)
    np.testing.assert_allclose(so3_np.quat_to_matrix(q[0]), R[0], atol=1e-12)  # unbatched
    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, rng.normal(size=(50, 3))
    np.testing.assert_allclose(so3_np.transform_inverse(T) @ T, np.tile(np.eye(4), (50, 1, 1)), atol=1e-12)
    a, b = np.array([1.0, 2, 3]), np.array([4.0, 5, 6])
    np.testing.assert_allclose(so3_np.skew(a) @ b, np.cross(a, b))
