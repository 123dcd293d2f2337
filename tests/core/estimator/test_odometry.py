"""Odometry chaining: frame change to the body, first-order covariance compounding, REP 103 order."""

from __future__ import annotations

import numpy as np

from dynadepth_core.estimator import cov_to_ros, vec_to_ros
from dynadepth_core.estimator.odometry import (
    OdometryChain,
    gravity_aligned_rotation,
    relative_to_body,
    twist_from_relative,
)
from dynadepth_core.geometry.so3_np import so3_exp, so3_log
from tests.core.estimator.sim import T_CB, inv


def make(phi: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = so3_exp(phi), p
    return T


def test_relative_to_body_is_conjugation_with_consistent_cov() -> None:
    rng = np.random.default_rng(0)
    T_c = make(np.array([0.01, -0.05, 0.02]), np.array([0.1, 0.0, 1.0]))
    cov_c = np.diag([1e-4, 2e-4, 3e-4, 1e-3, 2e-3, 3e-3])
    T_b, cov_b = relative_to_body(T_c, cov_c, T_CB)
    np.testing.assert_allclose(T_b, inv(T_CB) @ T_c @ T_CB, atol=1e-12)
    # Monte Carlo: perturb the camera motion (right rotation, additive translation), map, re-measure.
    L = np.linalg.cholesky(cov_c)
    errs = []
    for _ in range(4000):
        d = L @ rng.standard_normal(6)
        Tp = T_c.copy()
        Tp[:3, :3] = T_c[:3, :3] @ so3_exp(d[:3])
        Tp[:3, 3] += d[3:]
        Tb = inv(T_CB) @ Tp @ T_CB
        errs.append(np.concatenate([so3_log(T_b[:3, :3].T @ Tb[:3, :3]), Tb[:3, 3] - T_b[:3, 3]]))
    emp = np.cov(np.array(errs).T)
    np.testing.assert_allclose(emp, cov_b, atol=0.08 * np.abs(cov_b).max())


def test_compounding_matches_monte_carlo() -> None:
    rng = np.random.default_rng(1)
    chain = OdometryChain(initial_cov=0.0)
    chain.start(so3_exp(np.array([0.0, 0.0, 0.7])))
    chain.cov_pose = np.diag([1e-3, 1e-3, 2e-3, 1e-2, 1e-2, 1e-2])  # a pose with uncertainty
    T0, P0 = chain.T_odom_base.copy(), chain.cov_pose.copy()
    T_rel = make(np.array([0.02, 0.01, 0.1]), np.array([1.0, 0.2, 0.05]))
    cov_rel = np.diag([2e-4, 1e-4, 3e-4, 4e-3, 1e-3, 2e-3])
    T1, P1 = chain.step(T_rel, cov_rel)
    np.testing.assert_allclose(T1, T0 @ T_rel, atol=1e-9)
    L0, L1 = np.linalg.cholesky(P0), np.linalg.cholesky(cov_rel)
    errs = []
    for _ in range(6000):
        d0, d1 = L0 @ rng.standard_normal(6), L1 @ rng.standard_normal(6)
        Tk = T0.copy()
        Tk[:3, :3] = so3_exp(d0[:3]) @ T0[:3, :3]  # left perturbation in odom
        Tk[:3, 3] += d0[3:]
        Tr = T_rel.copy()
        Tr[:3, :3] = T_rel[:3, :3] @ so3_exp(d1[:3])  # right perturbation of the relative motion
        Tr[:3, 3] += d1[3:]
        Tn = Tk @ Tr
        errs.append(np.concatenate([so3_log(Tn[:3, :3] @ T1[:3, :3].T), Tn[:3, 3] - T1[:3, 3]]))
    emp = np.cov(np.array(errs).T)
    np.testing.assert_allclose(emp, P1, atol=0.06 * np.abs(P1).max())
    assert np.allclose(P1, P1.T) and np.linalg.eigvalsh(P1).min() > 0


def test_gravity_alignment_and_twist() -> None:
    g_b = so3_exp(np.array([0.1, -0.2, 0.5])).T @ np.array([0, 0, 9.81])  # a tilted, yawed IMU at rest
    R_ob = gravity_aligned_rotation(g_b)
    np.testing.assert_allclose(R_ob @ g_b, [0, 0, 9.81], atol=1e-9)
    np.testing.assert_allclose(R_ob @ R_ob.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(gravity_aligned_rotation(np.array([0.0, 0.0, -9.8])) @ [0, 0, -1.0], [0, 0, 1.0])
    T_rel = make(np.array([0.0, 0.0, 0.05]), np.array([1.0, 0.0, 0.0]))
    twist, cov = twist_from_relative(T_rel, np.eye(6) * 1e-4, 0.1)
    np.testing.assert_allclose(twist[:3], [0, 0, 0.5], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(twist[3:]), 10.0)
    np.testing.assert_allclose(np.diag(cov), 1e-2)


def test_ros_order() -> None:
    cov = np.arange(36.0).reshape(6, 6)
    ros = cov_to_ros(cov)
    assert ros[0, 0] == cov[3, 3] and ros[3, 3] == cov[0, 0] and ros[0, 3] == cov[3, 0]
    np.testing.assert_array_equal(vec_to_ros(np.arange(6.0)), [3, 4, 5, 0, 1, 2])
