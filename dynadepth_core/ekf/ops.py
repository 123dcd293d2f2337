"""Array back ends of the EKF: one filter implementation, run on torch (training) or numpy (node).

The propagation, update, injection and carry of :mod:`dynadepth_core.ekf` are written once
against the small set of primitives below. ``TORCH`` calls exactly what the torch code always did
(``geometry.so3``, ``torch.linalg``): batched, differentiable, any device. ``NUMPY`` runs the same
code on float64 numpy arrays, where the per-operation dispatch is ~10x cheaper than torch's: the
node's per-frame filter is ~1 ms instead of ~10-20 ms (docs/EKF.md, benchmarks/bench_ekf.py).

Its exp/log/skew are the project's numpy SO(3) set (``geometry.so3_np``); ``J_r^-1``, which that set
lacks, is transcribed here from ``geometry.so3.left_jacobian_inv`` (same formula, threshold and
series). ``tests/core/ekf/test_backends.py`` checks both back ends against each other on the
functions and on whole filter runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from dynadepth_core.geometry import so3 as torch_so3
from dynadepth_core.geometry import so3_np

Array = Any
"""A ``torch.Tensor`` (TORCH) or a float64 ``numpy.ndarray`` (NUMPY)."""


class LinAlgFailure(Exception):
    """A Cholesky factorisation failed in either back end."""


class _TorchOps:
    name = "torch"
    skew = staticmethod(torch_so3.skew)
    so3_exp = staticmethod(torch_so3.so3_exp)
    so3_log = staticmethod(torch_so3.so3_log)
    right_jacobian_inv = staticmethod(torch_so3.right_jacobian_inv)
    make_transform = staticmethod(torch_so3.make_transform)

    @staticmethod
    def eye(n: int, like: Array) -> Array:
        return torch.eye(n, dtype=like.dtype, device=like.device)

    @staticmethod
    def zeros(shape: tuple[int, ...], like: Array) -> Array:
        return like.new_zeros(*shape)

    @staticmethod
    def full(shape: tuple[int, ...], value: float, like: Array) -> Array:
        return torch.full(shape, value, dtype=like.dtype, device=like.device)

    @staticmethod
    def swap(x: Array) -> Array:
        return x.transpose(-1, -2)

    @staticmethod
    def stack(xs: list[Array], axis: int) -> Array:
        return torch.stack(xs, axis)

    @staticmethod
    def cat(xs: tuple[Array, ...], axis: int) -> Array:
        return torch.cat(xs, axis)

    @staticmethod
    def cumsum(x: Array, axis: int) -> Array:
        return torch.cumsum(x, axis)

    @staticmethod
    def diagonal(x: Array) -> Array:
        return torch.diagonal(x, dim1=-2, dim2=-1)

    @staticmethod
    def clamp_min(x: Array, value: float) -> Array:
        return x.clamp_min(value)

    @staticmethod
    def sqrt(x: Array) -> Array:
        return x.sqrt()

    @staticmethod
    def cholesky_ex(x: Array) -> tuple[Array, bool]:
        L, info = torch.linalg.cholesky_ex(x)
        return L, bool((info > 0).any())

    @staticmethod
    def cholesky_retry(S_n: Array, jitter: float) -> Array:
        """Retry the failing items with a dominating jitter; raise :class:`LinAlgFailure`."""
        _, info = torch.linalg.cholesky_ex(S_n)
        bad = (info > 0)[:, None, None]
        eye6 = torch.eye(S_n.shape[-1], dtype=S_n.dtype, device=S_n.device)
        S_n = torch.where(bad, S_n + jitter * eye6, S_n)
        try:
            return torch.linalg.cholesky(S_n)
        except torch.linalg.LinAlgError as err:
            raise LinAlgFailure(str(err)) from err

    @staticmethod
    def cholesky_solve(B: Array, L: Array) -> Array:
        return torch.cholesky_solve(B, L)

    @staticmethod
    def solve_lower(L: Array, b: Array) -> Array:
        return torch.linalg.solve_triangular(L, b, upper=False)

    @staticmethod
    def gain_norm(HK: Array) -> Array:
        with torch.no_grad():
            return torch.linalg.matrix_norm(HK) / 6**0.5

    @staticmethod
    def where(cond: Array, a: Array, b: Array) -> Array:
        return torch.where(cond, a, b)

    @staticmethod
    def tiny(x: Array) -> float:
        return 1e-150 if x.dtype == torch.float64 else 1e-18

    @staticmethod
    def rotation_chain(R0: Array, step_R: Array) -> Array:
        """``R_i = R_{i-1} step_i`` from ``R0 (B,3,3)``, ``step_R (B,S,3,3)`` -> ``(B,S+1,3,3)``."""
        rots = [R0]
        for i in range(step_R.shape[1]):
            rots.append(rots[-1] @ step_R[:, i])
        return torch.stack(rots, 1)

    @staticmethod
    def covariance_chain(P0: Array, Phi: Array, Q_d: Array) -> Array:
        """``P <- Phi_i P Phi_i^T + Q_i`` over the steps of ``Phi, Q_d (B,S,18,18)``, ``P0 (B,18,18)``."""
        Phi_T = Phi.transpose(-1, -2)
        P = P0
        for i in range(Phi.shape[1]):
            P = Phi[:, i] @ P @ Phi_T[:, i] + Q_d[:, i]
        return P


_EYE = {n: np.eye(n) for n in (3, 6, 18)}


_SMALL = 1e-4  # geometry.so3._small_threshold for float64


def _np_theta(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    theta2 = (phi * phi).sum(-1)
    small = theta2 < _SMALL
    return theta2, small, np.sqrt(np.where(small, 1.0, theta2))


def _np_right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """``J_r(phi)^-1 = J_l(-phi)^-1 = I + phi^/2 + D (phi^)^2`` (``geometry.so3.left_jacobian_inv``)."""
    theta2, small, theta = _np_theta(phi)
    one_minus_c = np.where(small, 1.0, 1 - np.cos(theta))
    d = np.where(small, 1.0 / 12 + theta2 / 720 + theta2 * theta2 / 30240,
                 1 / (theta * theta) - np.sin(theta) / (2 * theta * one_minus_c))
    k = so3_np.skew(-phi)
    return np.eye(3) - 0.5 * k + d[..., None, None] * (k @ k)


def _np_make_transform(rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    out = np.zeros((*rot.shape[:-2], 4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = trans
    out[..., 3, 3] = 1.0
    return out


def _np_solve_lower(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``L x = b`` for lower-triangular ``L (B, n, n)``, ``b (B, n, m)`` (LAPACK; exact for triangular L)."""
    return np.linalg.solve(L, b)


class _NumpyOps:
    name = "numpy"
    # exp/log/skew: the project's one numpy SO(3) set (geometry.so3_np, tested against geometry.so3)
    skew = staticmethod(so3_np.skew)
    so3_exp = staticmethod(so3_np.so3_exp)
    so3_log = staticmethod(so3_np.so3_log)
    right_jacobian_inv = staticmethod(_np_right_jacobian_inv)
    make_transform = staticmethod(_np_make_transform)

    @staticmethod
    def eye(n: int, like: Array) -> Array:
        return _EYE[n] if n in _EYE else np.eye(n)

    @staticmethod
    def zeros(shape: tuple[int, ...], like: Array) -> Array:
        return np.zeros(shape)

    @staticmethod
    def full(shape: tuple[int, ...], value: float, like: Array) -> Array:
        return np.full(shape, value)

    @staticmethod
    def swap(x: Array) -> Array:
        return np.swapaxes(x, -1, -2)

    @staticmethod
    def stack(xs: list[Array], axis: int) -> Array:
        return np.stack(xs, axis)

    @staticmethod
    def cat(xs: tuple[Array, ...], axis: int) -> Array:
        return np.concatenate(xs, axis)

    @staticmethod
    def cumsum(x: Array, axis: int) -> Array:
        return np.cumsum(x, axis)

    @staticmethod
    def diagonal(x: Array) -> Array:
        return np.diagonal(x, axis1=-2, axis2=-1)

    @staticmethod
    def clamp_min(x: Array, value: float) -> Array:
        return np.maximum(x, value)

    @staticmethod
    def sqrt(x: Array) -> Array:
        return np.sqrt(x)

    @staticmethod
    def cholesky_ex(x: Array) -> tuple[Array, bool]:
        try:
            return np.linalg.cholesky(x), False
        except np.linalg.LinAlgError:
            return x, True

    @staticmethod
    def cholesky_retry(S_n: Array, jitter: float) -> Array:
        out = np.empty_like(S_n)
        eye = np.eye(S_n.shape[-1])
        for i in range(S_n.shape[0]):
            try:
                out[i] = np.linalg.cholesky(S_n[i])
            except np.linalg.LinAlgError:
                try:
                    out[i] = np.linalg.cholesky(S_n[i] + jitter * eye)
                except np.linalg.LinAlgError as err:
                    raise LinAlgFailure(str(err)) from err
        return out

    @staticmethod
    def cholesky_solve(B: Array, L: Array) -> Array:
        return np.linalg.solve(np.swapaxes(L, -1, -2), np.linalg.solve(L, B))

    solve_lower = staticmethod(_np_solve_lower)

    @staticmethod
    def gain_norm(HK: Array) -> Array:
        return np.sqrt((HK * HK).sum((-1, -2))) / 6**0.5

    @staticmethod
    def where(cond: Array, a: Array, b: Array) -> Array:
        return np.where(cond, a, b)

    @staticmethod
    def tiny(x: Array) -> float:
        return 1e-150

    # The two sequential loops on 2-D slices: numpy's stacked matmul costs several us per call.
    @staticmethod
    def rotation_chain(R0: Array, step_R: Array) -> Array:
        out = np.empty((step_R.shape[0], step_R.shape[1] + 1, 3, 3))
        for b in range(step_R.shape[0]):
            R, steps, dst = R0[b], step_R[b], out[b]
            dst[0] = R
            for i in range(steps.shape[0]):
                R = R @ steps[i]
                dst[i + 1] = R
        return out

    @staticmethod
    def covariance_chain(P0: Array, Phi: Array, Q_d: Array) -> Array:
        out = np.empty_like(P0)
        Phi_T = np.swapaxes(Phi, -1, -2)
        for b in range(P0.shape[0]):
            P, F, FT, Q = P0[b], Phi[b], Phi_T[b], Q_d[b]
            for i in range(F.shape[0]):
                P = F[i] @ P @ FT[i] + Q[i]
            out[b] = P
        return out


TORCH = _TorchOps()
NUMPY = _NumpyOps()
Ops = _TorchOps | _NumpyOps

__all__ = ["NUMPY", "TORCH", "Array", "LinAlgFailure", "Ops"]
