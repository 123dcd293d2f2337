"""SO(3) and SE(3) in batched, differentiable torch (float32 and float64, any device).

Conventions (see :mod:`dynadepth_core.conventions`): rotation vectors ``phi`` are axis * angle in
rad; ``Exp``/``Log`` map between ``so(3)`` and ``SO(3)``; quaternions are ``(x, y, z, w)`` as in
ROS ``geometry_msgs/Quaternion``. Every function takes leading batch dimensions ``(...)``.

The Jacobians follow Forster et al. (TRO 2017, "On-Manifold Preintegration") and Barfoot's
"State Estimation for Robotics": ``Exp(phi + dphi) ~= Exp(phi) Exp(J_r(phi) dphi)`` and
``Exp(phi + dphi) ~= Exp(J_l(phi) dphi) Exp(phi)``, with ``J_r(phi) = J_l(-phi)``.

Small angles use Taylor series below a dtype-dependent threshold so values and gradients are
finite at exactly zero; ``Log`` switches to the symmetric part of R near pi where the
antisymmetric part vanishes.
"""

from __future__ import annotations

import math

import torch

from dynadepth_core.errors import InputError

__all__ = [
    "exp_se3_components",
    "left_jacobian",
    "left_jacobian_inv",
    "make_transform",
    "matrix_to_quat",
    "quat_to_matrix",
    "right_jacobian",
    "right_jacobian_inv",
    "skew",
    "so3_exp",
    "so3_exp_and_right_jacobian",
    "so3_log",
    "transform_compose",
    "transform_inverse",
    "transform_points",
    "vee",
]


def _small_threshold(dtype: torch.dtype) -> float:
    """theta^2 below which the Taylor series is used (accurate to ~eps for that dtype)."""
    return 1e-4 if dtype == torch.float64 else 1e-2


def _check_last(x: torch.Tensor, shape: tuple[int, ...], name: str) -> None:
    if tuple(x.shape[-len(shape):]) != shape:
        raise InputError(f"{name} must have shape (..., {', '.join(map(str, shape))}), got {tuple(x.shape)}")


def skew(v: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix: ``skew(v) @ u == cross(v, u)``. ``v (..., 3)`` -> ``(..., 3, 3)``."""
    _check_last(v, (3,), "v")
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack(
        (torch.stack((o, -z, y), -1), torch.stack((z, o, -x), -1), torch.stack((-y, x, o), -1)), -2
    )


def vee(m: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`skew` on the antisymmetric part. ``m (..., 3, 3)`` -> ``(..., 3)``."""
    _check_last(m, (3, 3), "m")
    return 0.5 * torch.stack(
        (m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]), -1
    )


def _theta2_and_safe(phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``theta^2``, a mask of small angles, and ``theta`` computed safely (1 where small)."""
    theta2 = (phi * phi).sum(-1)
    small = theta2 < _small_threshold(phi.dtype)
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    return theta2, small, theta


def _coeffs(phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``A = sin t / t``, ``B = (1 - cos t) / t^2``, ``C = (t - sin t) / t^3`` for ``t = |phi|``."""
    theta2, small, theta = _theta2_and_safe(phi)
    s, c = torch.sin(theta), torch.cos(theta)
    a = torch.where(small, 1 - theta2 / 6 + theta2 * theta2 / 120, s / theta)
    b = torch.where(small, 0.5 - theta2 / 24 + theta2 * theta2 / 720, (1 - c) / (theta * theta))
    cc = torch.where(small, 1.0 / 6 - theta2 / 120 + theta2 * theta2 / 5040, (theta - s) / theta**3)
    return a, b, cc


def so3_exp(phi: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula. ``phi (..., 3)`` rad -> ``R (..., 3, 3)``."""
    _check_last(phi, (3,), "phi")
    a, b, _ = _coeffs(phi)
    k = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device).expand(k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(rot: torch.Tensor) -> torch.Tensor:
    """Rotation vector of ``rot (..., 3, 3)`` -> ``(..., 3)``, angle in [0, pi].

    Uses ``atan2(|w|, (tr - 1) / 2)`` with ``w = vee(R - R^T) / 2 = sin(theta) n`` (accurate at all
    angles), a Taylor series near 0, and the symmetric part ``(R + R^T)/2 - cos(theta) I =
    (1 - cos(theta)) n n^T`` near pi where ``w`` carries no direction.
    """
    _check_last(rot, (3, 3), "rot")
    w = vee(rot)
    cos_t = ((rot[..., 0, 0] + rot[..., 1, 1] + rot[..., 2, 2]) - 1) * 0.5
    sin2 = (w * w).sum(-1)
    pos = sin2 > 0
    sin_t = torch.where(pos, torch.sqrt(torch.where(pos, sin2, torch.ones_like(sin2))), torch.zeros_like(sin2))
    theta = torch.atan2(sin_t, cos_t.clamp(-1.0, 1.0))
    # Regular and near-zero branch: phi = w * theta / sin(theta); near 0 the series in
    # s^2 = sin^2(theta) (theta/sin(theta) = 1 + s^2/6 + 3 s^4/40 + ...) keeps gradients finite.
    near_zero = (sin2 < _small_threshold(rot.dtype)) & (cos_t > 0)
    safe_sin = torch.where(near_zero | ~pos, torch.ones_like(sin_t), sin_t)
    factor = torch.where(near_zero, 1 + sin2 / 6 + 3 * sin2 * sin2 / 40, theta / safe_sin)
    phi_regular = w * factor[..., None]
    # Near-pi branch (cos < -0.9): axis from the symmetric part, sign from w.
    eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
    sym = 0.5 * (rot + rot.transpose(-1, -2)) - cos_t[..., None, None] * eye
    one_minus_cos = (1 - cos_t).clamp_min(1e-12)
    nn_t = sym / one_minus_cos[..., None, None]
    diag = torch.diagonal(nn_t, dim1=-2, dim2=-1)
    idx = diag.argmax(-1)
    col = torch.gather(nn_t, -1, idx[..., None, None].expand(*nn_t.shape[:-1], 1)).squeeze(-1)
    col_norm_sq = torch.gather(diag, -1, idx[..., None]).squeeze(-1).clamp_min(1e-12)
    axis = col / torch.sqrt(col_norm_sq)[..., None]
    sign = torch.where((axis * w).sum(-1) < 0, -torch.ones_like(cos_t), torch.ones_like(cos_t))
    phi_pi = axis * (sign * theta)[..., None]
    near_pi = cos_t < -0.9
    return torch.where(near_pi[..., None], phi_pi, phi_regular)


def left_jacobian(phi: torch.Tensor) -> torch.Tensor:
    """``J_l(phi) = I + B phi^ + C (phi^)^2``. ``phi (..., 3)`` -> ``(..., 3, 3)``."""
    _check_last(phi, (3,), "phi")
    _, b, c = _coeffs(phi)
    k = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device).expand(k.shape)
    return eye + b[..., None, None] * k + c[..., None, None] * (k @ k)


def left_jacobian_inv(phi: torch.Tensor) -> torch.Tensor:
    """``J_l(phi)^-1 = I - phi^/2 + D (phi^)^2``, ``D = 1/t^2 - sin t / (2 t (1 - cos t))``.

    Finite for ``|phi| < 2 pi`` (written with ``sin/(1-cos)`` so it is stable at pi).
    """
    _check_last(phi, (3,), "phi")
    theta2, small, theta = _theta2_and_safe(phi)
    s, c = torch.sin(theta), torch.cos(theta)
    one_minus_c = torch.where(small, torch.ones_like(c), 1 - c)
    d = torch.where(
        small,
        1.0 / 12 + theta2 / 720 + theta2 * theta2 / 30240,
        1 / (theta * theta) - s / (2 * theta * one_minus_c),
    )
    k = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device).expand(k.shape)
    return eye - 0.5 * k + d[..., None, None] * (k @ k)


def right_jacobian(phi: torch.Tensor) -> torch.Tensor:
    """``J_r(phi) = J_l(-phi)``."""
    return left_jacobian(-phi)


def so3_exp_and_right_jacobian(phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(Exp(phi), J_r(phi))`` in one pass (the preintegration hot path).

    ``phi (..., 3)`` -> two ``(..., 3, 3)``; equal to :func:`so3_exp` and :func:`right_jacobian`.
    Written entry by entry with ``(phi^)^2 = phi phi^T - theta^2 I``, which avoids batched 3x3
    products (slow for large batches of tiny matrices on CPU).
    """
    _check_last(phi, (3,), "phi")
    a, b, c = _coeffs(phi)
    x, y, z = phi.unbind(-1)
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    t2 = xx + yy + zz
    ax, ay, az, bx, by, bz = a * x, a * y, a * z, b * x, b * y, b * z
    bxy, bxz, byz, cxy, cxz, cyz = b * xy, b * xz, b * yz, c * xy, c * xz, c * yz
    rot = torch.stack(
        (1 - b * (yy + zz), bxy - az, bxz + ay,
         bxy + az, 1 - b * (xx + zz), byz - ax,
         bxz - ay, byz + ax, 1 - b * (xx + yy)),
        -1,
    )
    jr = torch.stack(
        (1 + c * (xx - t2), bz + cxy, cxz - by,
         cxy - bz, 1 + c * (yy - t2), bx + cyz,
         by + cxz, cyz - bx, 1 + c * (zz - t2)),
        -1,
    )
    shape = (*phi.shape[:-1], 3, 3)
    return rot.reshape(shape), jr.reshape(shape)


def right_jacobian_inv(phi: torch.Tensor) -> torch.Tensor:
    """``J_r(phi)^-1 = J_l(-phi)^-1``."""
    return left_jacobian_inv(-phi)


def quat_to_matrix(q_xyzw: torch.Tensor) -> torch.Tensor:
    """Unit quaternion ``(..., 4)`` in ROS order ``(x, y, z, w)`` -> ``R (..., 3, 3)``.

    The quaternion is normalised first; a zero quaternion raises :class:`InputError`.
    """
    _check_last(q_xyzw, (4,), "q_xyzw")
    norm = q_xyzw.norm(dim=-1, keepdim=True)
    if bool((norm == 0).any()):
        raise InputError("quaternion of zero norm: check the orientation field (x, y, z, w)")
    x, y, z, w = (q_xyzw / norm).unbind(-1)
    return torch.stack(
        (
            torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)), -1),
            torch.stack((2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)), -1),
            torch.stack((2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)), -1),
        ),
        -2,
    )


def matrix_to_quat(rot: torch.Tensor) -> torch.Tensor:
    """``R (..., 3, 3)`` -> unit quaternion ``(..., 4)`` as ``(x, y, z, w)`` with ``w >= 0``.

    Shepperd's method: of the four algebraically equal formulas, each element uses the one with
    the largest (best conditioned) denominator.
    """
    _check_last(rot, (3, 3), "rot")
    m00, m11, m22 = rot[..., 0, 0], rot[..., 1, 1], rot[..., 2, 2]
    m01, m02, m10 = rot[..., 0, 1], rot[..., 0, 2], rot[..., 1, 0]
    m12, m20, m21 = rot[..., 1, 2], rot[..., 2, 0], rot[..., 2, 1]
    cands_sq = torch.stack(
        (1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22), -1
    )
    best = cands_sq.argmax(-1)
    root = torch.sqrt(cands_sq.clamp_min(1e-12))  # 2|x|, 2|y|, 2|z|, 2|w| for the chosen one
    # Each row: quaternion (x, y, z, w) * 4 * component, from the chosen component.
    qx = torch.stack((root[..., 0] ** 2, m01 + m10, m02 + m20, m21 - m12), -1) / (2 * root[..., :1])
    qy = torch.stack((m01 + m10, root[..., 1] ** 2, m12 + m21, m02 - m20), -1) / (2 * root[..., 1:2])
    qz = torch.stack((m02 + m20, m12 + m21, root[..., 2] ** 2, m10 - m01), -1) / (2 * root[..., 2:3])
    qw = torch.stack((m21 - m12, m02 - m20, m10 - m01, root[..., 3] ** 2), -1) / (2 * root[..., 3:4])
    all_q = torch.stack((qx, qy, qz, qw), -2)  # (..., 4 candidates, 4)
    q = torch.gather(all_q, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., 3:4] < 0, -q, q)


def make_transform(rot: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
    """``R (..., 3, 3)``, ``p (..., 3)`` -> homogeneous ``T (..., 4, 4)``."""
    _check_last(rot, (3, 3), "rot")
    _check_last(trans, (3,), "trans")
    batch = torch.broadcast_shapes(rot.shape[:-2], trans.shape[:-1])
    top = torch.cat((rot.expand(*batch, 3, 3), trans.expand(*batch, 3)[..., None]), -1)
    bottom = torch.zeros(*batch, 1, 4, dtype=rot.dtype, device=rot.device)
    bottom[..., 0, 3] = 1
    return torch.cat((top, bottom), -2)


def transform_inverse(t_ab: torch.Tensor) -> torch.Tensor:
    """``T_ab (..., 4, 4)`` -> ``T_ba``, using ``R^T`` (no general matrix inverse)."""
    _check_last(t_ab, (4, 4), "t_ab")
    r_ba = t_ab[..., :3, :3].transpose(-1, -2)
    p_ba = -(r_ba @ t_ab[..., :3, 3:4]).squeeze(-1)
    return make_transform(r_ba, p_ba)


def transform_compose(t_ab: torch.Tensor, t_bc: torch.Tensor) -> torch.Tensor:
    """``T_ac = T_ab @ T_bc`` (both ``(..., 4, 4)``)."""
    _check_last(t_ab, (4, 4), "t_ab")
    _check_last(t_bc, (4, 4), "t_bc")
    return t_ab @ t_bc


def transform_points(t_ab: torch.Tensor, x_b: torch.Tensor) -> torch.Tensor:
    """``x_a = R_ab x_b + p_ab``; ``T_ab (..., 4, 4)``, ``x_b (..., N, 3)`` -> ``(..., N, 3)``."""
    _check_last(t_ab, (4, 4), "t_ab")
    _check_last(x_b, (3,), "x_b")
    return x_b @ t_ab[..., None, :3, :3].squeeze(-3).transpose(-1, -2) + t_ab[..., None, :3, 3]


def exp_se3_components(phi: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
    """Pose from a rotation vector and a translation (not the SE(3) exponential's V matrix):
    ``T = [Exp(phi), p]``. This is how pose nets and the EKF parameterise a relative pose.
    ``phi (..., 3)``, ``p (..., 3)`` -> ``(..., 4, 4)``."""
    return make_transform(so3_exp(phi), trans)


PI = math.pi
