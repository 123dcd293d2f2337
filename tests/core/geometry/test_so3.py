"""SO(3)/SE(3): Exp/Log (near 0 and pi), Jacobians, quaternions, transforms (issue #3 items 4, 5)."""

from __future__ import annotations

import math

import pytest
import torch

from dynadepth_core.errors import InputError
from dynadepth_core.geometry import (
    left_jacobian,
    left_jacobian_inv,
    make_transform,
    matrix_to_quat,
    quat_to_matrix,
    right_jacobian,
    right_jacobian_inv,
    skew,
    so3_exp,
    so3_exp_and_right_jacobian,
    so3_log,
    transform_compose,
    transform_inverse,
    transform_points,
    vee,
)

f64 = torch.float64


def _random_phi(n: int, max_angle: float, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=f64), dim=-1)
    return axis * (torch.rand(n, 1, generator=g, dtype=f64) * max_angle)


def test_exp_hand_value_and_orthogonality() -> None:
    R = so3_exp(torch.tensor([0.0, 0.0, math.pi / 2], dtype=f64))
    assert torch.allclose(R, torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=f64), atol=1e-15)
    Rs = so3_exp(_random_phi(100, 3.1))
    assert torch.allclose(Rs @ Rs.transpose(-1, -2), torch.eye(3, dtype=f64).expand(100, 3, 3), atol=1e-14)
    assert torch.allclose(torch.linalg.det(Rs), torch.ones(100, dtype=f64), atol=1e-14)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 2e-5)])
def test_log_inverts_exp_at_all_angles(dtype: torch.dtype, tol: float) -> None:
    phi = _random_phi(200, math.pi - 1e-3).to(dtype)
    assert torch.allclose(so3_log(so3_exp(phi)), phi, atol=tol)
    # Tiny angles (Taylor branch) and exactly zero.
    tiny = torch.tensor([[1e-9, -2e-9, 3e-9], [0.0, 0.0, 0.0], [1e-4, 0, 0]], dtype=dtype)
    assert torch.allclose(so3_log(so3_exp(tiny)), tiny, atol=tol * 1e-3, rtol=1e-5)
    assert torch.equal(so3_exp(torch.zeros(3, dtype=dtype)), torch.eye(3, dtype=dtype))


@pytest.mark.parametrize("delta", [0.0, 1e-9, 1e-6, 1e-3])
def test_log_near_pi(delta: float) -> None:
    axis = torch.nn.functional.normalize(torch.tensor([0.3, -0.5, 0.8], dtype=f64), dim=0)
    phi = axis * (math.pi - delta)
    out = so3_log(so3_exp(phi))
    assert torch.isfinite(out).all()
    # At exactly pi, phi and -phi are the same rotation; otherwise the sign must be kept.
    if delta == 0.0:
        assert torch.allclose(so3_exp(out), so3_exp(phi), atol=1e-12)
        assert out.norm().item() == pytest.approx(math.pi, abs=1e-12)
    else:
        assert (out - phi).abs().max() < 1e-12


def test_jacobian_identities() -> None:
    phi = _random_phi(20, 2.5, seed=3)
    dphi = 1e-6 * _random_phi(20, 1.0, seed=4)
    # Exp(phi + d) ~= Exp(phi) Exp(J_r d) ~= Exp(J_l d) Exp(phi) to O(|d|^2).
    lhs = so3_exp(phi + dphi)
    right = so3_exp(phi) @ so3_exp((right_jacobian(phi) @ dphi[..., None])[..., 0])
    left = so3_exp((left_jacobian(phi) @ dphi[..., None])[..., 0]) @ so3_exp(phi)
    assert (lhs - right).abs().max() < 1e-11 and (lhs - left).abs().max() < 1e-11
    eye = torch.eye(3, dtype=f64).expand(20, 3, 3)
    assert torch.allclose(left_jacobian_inv(phi) @ left_jacobian(phi), eye, atol=1e-12)
    assert torch.allclose(right_jacobian_inv(phi) @ right_jacobian(phi), eye, atol=1e-12)
    assert torch.allclose(right_jacobian(phi), left_jacobian(-phi))
    both = torch.cat((phi, torch.zeros(1, 3, dtype=f64), torch.full((1, 3), 1e-5, dtype=f64)))
    rot, jr = so3_exp_and_right_jacobian(both)
    assert torch.allclose(rot, so3_exp(both), atol=1e-15) and torch.allclose(jr, right_jacobian(both), atol=1e-15)
    small = torch.tensor([1e-7, 0.0, -1e-7], dtype=f64)
    assert torch.allclose(left_jacobian(small), torch.eye(3, dtype=f64) + 0.5 * skew(small), atol=1e-14)
    v = torch.tensor([1.0, 2.0, 3.0], dtype=f64)
    assert torch.equal(vee(skew(v)), v)
    u = torch.tensor([0.5, -1, 2], dtype=f64)
    assert torch.allclose(skew(v) @ u, torch.linalg.cross(v, u))


def test_gradcheck_exp_log() -> None:
    phi = _random_phi(4, 2.8, seed=5).requires_grad_()
    assert torch.autograd.gradcheck(so3_exp, (phi,))
    assert torch.autograd.gradcheck(lambda p: so3_log(so3_exp(p)), (phi,))
    assert torch.autograd.gradcheck(left_jacobian_inv, (phi,))
    # The near-pi branch of Log (cos < -0.9) is differentiable too.
    near_pi = torch.nn.functional.normalize(torch.tensor([[0.3, -0.5, 0.8]], dtype=f64), dim=-1) * 3.1
    rot = so3_exp(near_pi).requires_grad_()
    assert torch.autograd.gradcheck(so3_log, (rot,))
    # Gradients stay finite at exactly zero (Taylor branches).
    zero = torch.zeros(2, 3, dtype=f64, requires_grad=True)
    assert torch.autograd.gradcheck(so3_exp, (zero,))
    (so3_log(so3_exp(zero)).sum()).backward()
    assert zero.grad is not None and torch.allclose(zero.grad, torch.ones_like(zero))


def test_quaternions_ros_order() -> None:
    half = math.sqrt(0.5)
    R = quat_to_matrix(torch.tensor([0.0, 0.0, half, half], dtype=f64))  # 90 deg about z
    assert torch.allclose(R, so3_exp(torch.tensor([0.0, 0.0, math.pi / 2], dtype=f64)), atol=1e-15)
    Rs = so3_exp(_random_phi(100, math.pi, seed=6))
    q = matrix_to_quat(Rs)
    assert (q[:, 3] >= 0).all()
    assert torch.allclose(quat_to_matrix(q), Rs, atol=1e-13)
    assert torch.allclose(quat_to_matrix(2.5 * q), Rs, atol=1e-13)  # normalised first
    with pytest.raises(InputError, match="zero norm"):
        quat_to_matrix(torch.zeros(4))


def test_transforms() -> None:
    R_ab = so3_exp(torch.tensor([0.1, -0.4, 0.7], dtype=f64))
    T_ab = make_transform(R_ab, torch.tensor([1.0, 2.0, -3.0], dtype=f64))
    T_bc = make_transform(so3_exp(torch.tensor([-0.3, 0.2, 0.1], dtype=f64)), torch.tensor([0.5, 0, 0], dtype=f64))
    assert torch.allclose(transform_compose(T_ab, transform_inverse(T_ab)), torch.eye(4, dtype=f64), atol=1e-15)
    x_c = torch.tensor([[1.0, 0.0, 0.0], [0.0, 2.0, 5.0]], dtype=f64)
    x_a = transform_points(transform_compose(T_ab, T_bc), x_c)
    assert torch.allclose(x_a, transform_points(T_ab, transform_points(T_bc, x_c)), atol=1e-14)
    assert torch.allclose(x_a[0], R_ab @ (T_bc[:3, :3] @ x_c[0] + T_bc[:3, 3]) + T_ab[:3, 3])
    with pytest.raises(InputError, match=r"shape \(\.\.\., 4, 4\)"):
        transform_inverse(torch.eye(3))
