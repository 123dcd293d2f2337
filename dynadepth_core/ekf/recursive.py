"""Recursive mode for the node: carry v, g, biases and their covariance from frame to frame.

Training runs one filter per image pair (the paper); online we keep the filter running. After the
update at frame k+1 the relative-pose error restarts at zero in the new reference frame c_k+1 (it is
the frame we measure from), while velocity and gravity are re-expressed in c_k+1 axes and their
covariance, including the correlation they pick up from the rotation error, is carried with
:func:`dynadepth_core.ekf.carry_covariance` (``FusionResult.P_next``).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from dynadepth_core.ekf.config import EkfConfig, initial_covariance
from dynadepth_core.ekf.fusion import FusionResult, run_filter
from dynadepth_core.ekf.ops import Array
from dynadepth_core.imu.types import ImuInterval, ImuNoise

__all__ = ["CarriedState", "RecursiveEkf", "carry_state"]


class CarriedState(NamedTuple):
    """Filter state at the start of the next interval, in c_k+1 axes (B batch of filters).

    P0 (B,18,18) (pose block zero), v_ck (B,3) m/s, g_ck (B,3) m/s^2, bias_gyro (B,3) rad/s,
    bias_accel (B,3) m/s^2. Torch tensors here; the node's estimator holds the same record as
    float64 numpy arrays without the batch axis (``estimator.filter_state``).
    """

    P0: Array
    v_ck: Array
    g_ck: Array
    bias_gyro: Array
    bias_accel: Array


def carry_state(result: FusionResult) -> CarriedState:
    """The next interval's initial state from a :class:`FusionResult` (recursive mode)."""
    return CarriedState(result.P_next, result.v_ck1, result.g_ck1, result.bias_gyro, result.bias_accel)


class RecursiveEkf:
    """A running camera-centric EKF over consecutive frame intervals (B independent filters).

    Args:
        T_cb: (B,4,4) or (4,4) IMU -> camera extrinsics.
        v_ck: (B,3) initial IMU velocity in the first camera frame's axes [m/s].
        g_ck: (B,3) initial gravity (pointing up) in those axes [m/s^2].
        noise: continuous IMU noise densities.
        config: initial variances (used when ``P0`` is None) and numerical settings.
        P0: (B,18,18) initial error covariance, optional.
        bias_gyro, bias_accel: (B,3) initial biases, default zero.
        detach: cut the autograd graph between steps (True for the node: the graph would grow
            without bound).
    """

    def __init__(
        self,
        T_cb: torch.Tensor,
        v_ck: torch.Tensor,
        g_ck: torch.Tensor,
        noise: ImuNoise,
        config: EkfConfig | None = None,
        P0: torch.Tensor | None = None,
        bias_gyro: torch.Tensor | None = None,
        bias_accel: torch.Tensor | None = None,
        detach: bool = True,
    ) -> None:
        self.T_cb = T_cb
        self.noise = noise
        self.config = config or EkfConfig()
        self.detach = detach
        batch = v_ck.shape[0] if v_ck.dim() == 2 else 1
        v = v_ck.reshape(batch, 3)
        zeros = torch.zeros_like(v)
        self.state = CarriedState(
            initial_covariance(self.config, batch, v.dtype, v.device) if P0 is None else P0,
            v,
            g_ck.reshape(batch, 3).to(v),
            zeros if bias_gyro is None else bias_gyro.reshape(batch, 3).to(v),
            zeros if bias_accel is None else bias_accel.reshape(batch, 3).to(v),
        )
        self.steps = 0

    def step(
        self,
        interval: ImuInterval,
        meas_phi: torch.Tensor | None = None,
        meas_p: torch.Tensor | None = None,
        meas_cov: torch.Tensor | None = None,
    ) -> FusionResult:
        """Propagate over ``interval`` (B,N) and update with the measurement if one is given
        (``meas_phi (B,3)``, ``meas_p (B,3)``, ``meas_cov (B,6,6)``; all None: IMU only), then carry
        the state into the new camera frame. Returns the interval's :class:`FusionResult`."""
        s = self.state
        result = run_filter(
            interval, self.T_cb, s.v_ck, s.g_ck, self.noise, meas_phi, meas_p, meas_cov,
            P0=s.P0, bias_gyro=s.bias_gyro, bias_accel=s.bias_accel, config=self.config,
        )
        nxt = carry_state(result)
        if self.detach:
            nxt = CarriedState(*(t.detach() for t in nxt))
        self.state = nxt
        self.steps += 1
        return result

    def reset(
        self,
        v_ck: torch.Tensor,
        g_ck: torch.Tensor,
        P0: torch.Tensor | None = None,
        bias_gyro: torch.Tensor | None = None,
        bias_accel: torch.Tensor | None = None,
    ) -> None:
        """Restart from a new velocity/gravity (e.g. from the nets after a gap); biases are kept
        unless given."""
        batch = self.state.v_ck.shape[0]
        v = v_ck.reshape(batch, 3).to(self.state.v_ck)
        self.state = CarriedState(
            initial_covariance(self.config, batch, v.dtype, v.device) if P0 is None else P0.to(v),
            v,
            g_ck.reshape(batch, 3).to(v),
            self.state.bias_gyro if bias_gyro is None else bias_gyro.reshape(batch, 3).to(v),
            self.state.bias_accel if bias_accel is None else bias_accel.reshape(batch, 3).to(v),
        )
