"""EKF propagation over the IMU samples of one interval, in the camera frame c_k (paper Sec. 3.2).

Nominal state at time t in [t_k, t_k+1]: ``R_ck_bt``, ``p_ck_bt`` (the IMU body pose in c_k),
``v`` (IMU velocity in c_k axes), ``g`` (gravity in c_k axes, pointing up), biases ``b_g``, ``b_a``.
It starts at the extrinsics (``R_ck_bk = R_cb``, ``p_ck_bk = p_cb``) and is integrated with the
midpoint rule of DESIGN.md section 5, so the IMU-only end pose equals
``camera_centric_motion(preintegrate(...), T_cb, v, g)`` (paper Eq. 4-5).

Error state (right perturbation of the rotation, Eq. error_0/error_1):
``R = R_bar Exp(dphi)``, ``p = p_bar + dp``, ``v = v_bar + dv``, ``g = g_bar + dg``, ``b = b_bar + db``.
Its continuous model ``d(dx)/dt = F dx + G n`` with the paper's F and G (Sec. 3.2):

    F = [[-[w]x, 0, 0, 0, -I, 0],          G = [[-I, 0, 0, 0],
         [0, 0, I, 0, 0, 0],                    [0, 0, 0, 0],
         [-R [a]x, 0, 0, -I, 0, -R],            [0, 0, -R, 0],
         0, 0, 0]                               [0, 0, 0, 0], [0, I, 0, 0], [0, 0, 0, I]]

with ``w = w_m - b_g`` and ``a = a_m - b_a`` the bias-corrected specific force (the paper writes it
as ``R^T g + a_bar``; the same vector). Per IMU step of length dt (F at the step's midpoint):
``Phi = I + F dt + F^2 dt^2 / 2`` (Eq. for Phi), ``P <- Phi P Phi^T + Q_d`` with
``Q_d = int_0^dt Phi(s) G Q_c G^T Phi(s)^T ds``, approximated as ``Phi(dt/2) G Q_c G^T Phi(dt/2)^T dt``
(default) or, as the paper writes it, ``Phi(dt) G Q_c G^T Phi(dt)^T dt`` (``EkfConfig.qd_rule``).
Padding steps have dt = 0: Phi = I, Q_d = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

from dynadepth_core.ekf.config import SL_BA, SL_BG, SL_G, SL_P, SL_PHI, SL_V, STATE_DIM
from dynadepth_core.ekf.ops import TORCH, Array, Ops

__all__ = ["NominalState", "propagate"]


@dataclass
class NominalState:
    """Nominal filter state at the end of an interval, all in c_k (biases in b).

    R_ck_bt (B,3,3), p_ck_bt (B,3), v_ck (B,3) velocity at the end time in c_k axes, g_ck (B,3),
    bias_gyro (B,3), bias_accel (B,3), dt_s (B,) interval length in seconds;
    v_samples (B,N,3): the nominal velocity at every IMU sample (for measurements read inside the interval).
    """

    R_ck_bt: Array
    p_ck_bt: Array
    v_ck: Array
    g_ck: Array
    bias_gyro: Array
    bias_accel: Array
    dt_s: Array
    v_samples: Array | None = None


def _transition(omega: Array, accel: Array, R_mid: Array, dt: Array, ops: Ops = TORCH) -> Array:
    """``Phi = I + F dt + F^2 dt^2 / 2`` (...,18,18) for bias-corrected ``omega``, ``accel`` (...,3),
    the midpoint rotation ``R_mid`` (...,3,3) and the step ``dt`` (...) in s."""
    lead = tuple(omega.shape[:-1])
    eye3 = ops.eye(3, omega)
    F = ops.zeros((*lead, STATE_DIM, STATE_DIM), omega)
    F[..., SL_PHI, SL_PHI] = -ops.skew(omega)
    F[..., SL_PHI, SL_BG] = -eye3
    F[..., SL_P, SL_V] = eye3
    F[..., SL_V, SL_PHI] = -R_mid @ ops.skew(accel)
    F[..., SL_V, SL_G] = -eye3
    F[..., SL_V, SL_BA] = -R_mid
    Fdt = F * dt[..., None, None]
    return ops.eye(STATE_DIM, omega) + Fdt + 0.5 * (Fdt @ Fdt)


def propagate(
    gyro: Array,
    accel: Array,
    dt: Array,
    R_cb: Array,
    p_cb: Array,
    v_ck: Array,
    g_ck: Array,
    bias_gyro: Array,
    bias_accel: Array,
    P0: Array,
    q_diag: Array,
    qd_rule: str = "midpoint",
    ops: Ops = TORCH,
) -> tuple[NominalState, Array]:
    """Propagate the nominal state and the error covariance over one batch of intervals.

    gyro, accel (B,N,3) raw samples [rad/s, m/s^2] in b; dt (B,N-1) s (0 across padding);
    R_cb (B,3,3), p_cb (B,3) extrinsics; v_ck, g_ck, bias_gyro, bias_accel (B,3); P0 (B,18,18);
    q_diag (18,) ``diag(G Q_c G^T)``; qd_rule "midpoint" or "paper" (see :class:`EkfConfig`);
    ops: the array back end (:mod:`.ops`: torch tensors or float64 numpy arrays, same code).
    Returns the nominal end state and ``P (B,18,18)``. All tensors already share dtype and device
    (checked by the caller).

    Everything that does not depend on the previous step (per-step Exp, Phi, accelerations) is
    computed for all steps at once; only the 3x3 rotation chain and ``P`` are sequential.
    """
    steps = gyro.shape[1] - 1
    if steps == 0:
        nominal = NominalState(R_cb, p_cb, v_ck, g_ck, bias_gyro, bias_accel, dt.sum(-1), v_ck[:, None])
        return nominal, 0.5 * (P0 + ops.swap(P0))
    omega = 0.5 * (gyro[:, :-1] + gyro[:, 1:]) - bias_gyro[:, None]  # (B,S,3) midpoint rates
    acc_b = accel - bias_accel[:, None]  # (B,N,3) bias-corrected specific force
    rot_vec = omega * dt[..., None]
    step_R = ops.so3_exp(rot_vec)  # (B,S,3,3)
    R_all = ops.rotation_chain(R_cb, step_R)  # (B,N,3,3): R_ck_bt at every sample (sequential)
    # F at the step's midpoint (second-order accurate like the nominal midpoint rule).
    R_mid = R_all[:, :-1] @ ops.so3_exp(0.5 * rot_vec)
    acc_mid = 0.5 * (acc_b[:, :-1] + acc_b[:, 1:])
    Phi = _transition(omega, acc_mid, R_mid, dt, ops)  # (B,S,18,18)
    # Q_d = int_0^dt Phi(s) G Q_c G^T Phi(s)^T ds. The paper evaluates Phi at s = dt; the midpoint
    # s = dt/2 is the same integral to one order higher (the paper's rule overstates the
    # accelerometer part of the position variance by ~3/(2N) over N steps: +15% at 10 steps).
    Phi_q = Phi if qd_rule == "paper" else _transition(omega, acc_mid, R_mid, 0.5 * dt, ops)
    Q_d = (Phi_q * q_diag) @ ops.swap(Phi_q) * dt[..., None, None]  # (B,S,18,18)
    P = ops.covariance_chain(P0, Phi, Q_d)  # P <- Phi P Phi^T + Q_d per step (sequential)
    P = 0.5 * (P + ops.swap(P))
    # Nominal midpoint rule (DESIGN.md section 5) in c_k; gravity enters as -g (a_m ~ R^T (a + g)).
    acc_rot = (R_all @ acc_b[..., None]).squeeze(-1)  # (B,N,3)
    acc_ck = 0.5 * (acc_rot[:, :-1] + acc_rot[:, 1:]) - g_ck[:, None]  # (B,S,3)
    dv = acc_ck * dt[..., None]
    v_before = v_ck[:, None] + ops.cumsum(dv, 1) - dv  # velocity at the start of each step
    dp = v_before * dt[..., None] + 0.5 * acc_ck * (dt * dt)[..., None]
    v_end = v_ck + dv.sum(1)
    nominal = NominalState(
        R_all[:, -1], p_cb + dp.sum(1), v_end, g_ck, bias_gyro, bias_accel, dt.sum(-1),
        ops.cat((v_before, v_end[:, None]), 1),
    )
    return nominal, P
