"""KITTI-like vehicle motion with exact, analytic kinematics (C-infinity, so the IMU is well defined).

The body frame ``b`` is the IMU (``imu_link`` = ``base_link``), axes x forward, y left, z up (like
KITTI's OXTS unit). The world ``w`` (= ``odom``) is the street frame: x along the street, y to the
left, z up, the ground at z = 0.

Position (street frame):
    X(t) = u0 t - sum_i b_i / w_i (cos(w_i t + phi_i) - cos(phi_i))   forward speed u = X' in 5-15 m/s
    Y(t) = y_lane + sum_j a_j sin(k_j X(t) + psi_j)                   a lane-keeping meander
    Z(t) = z_imu + sum_m c_m sin(w_m t + phi_m)                       suspension heave (~1 cm)
Attitude: yaw = heading of the velocity (no side slip; :class:`SideSlipTrajectory` adds one), pitch =
suspension oscillation minus a squat/dive term proportional to the forward acceleration, roll = suspension oscillation;
``R_wb = Rz(yaw) Ry(pitch) Rx(roll)``. Every derivative is closed form, so
:meth:`VehicleTrajectory.state` returns exact velocity, acceleration and body rate at any time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dynadepth_core.data.synthetic.errors import SynthError
from dynadepth_core.imu.types import TrajectoryState

IMU_HEIGHT_M = 0.93
"""Height of the IMU above the road at rest [m] (KITTI's OXTS sits at about 0.93 m)."""


@dataclass(frozen=True)
class Sinusoids:
    """``sum_i amp_i sin(freq_i s + phase_i)`` and its derivatives in ``s``; arrays (n,)."""

    amp: np.ndarray
    freq: np.ndarray
    phase: np.ndarray

    def d(self, s: np.ndarray, order: int) -> np.ndarray:
        """The ``order``-th derivative (0..3) at ``s`` (N,) -> (N,)."""
        arg = np.multiply.outer(s, self.freq) + self.phase
        trig = (np.sin, np.cos, lambda x: -np.sin(x), lambda x: -np.cos(x))[order]
        return (self.amp * self.freq**order * trig(arg)).sum(-1)


def body_oscillations(rng: np.random.Generator) -> tuple[Sinusoids, Sinusoids, Sinusoids]:
    """``(heave [m], pitch [rad], roll [rad])`` suspension oscillations of a car body, two sinusoids each
    (periods 0.6-2.5 s). Draws 18 numbers from ``rng`` in a fixed order (seeded worlds depend on it)."""
    heave = Sinusoids(rng.uniform(0.004, 0.01, 2), 2 * np.pi / rng.uniform(0.6, 1.6, 2), rng.uniform(0, 6.3, 2))
    pitch = Sinusoids(
        np.deg2rad(rng.uniform(0.15, 0.35, 2)), 2 * np.pi / rng.uniform(0.7, 2.0, 2), rng.uniform(0, 6.3, 2)
    )
    roll = Sinusoids(np.deg2rad(rng.uniform(0.1, 0.3, 2)), 2 * np.pi / rng.uniform(0.8, 2.5, 2), rng.uniform(0, 6.3, 2))
    return heave, pitch, roll


def _euler_body_rate(
    yaw_d: np.ndarray, pitch: np.ndarray, pitch_d: np.ndarray, roll: np.ndarray, roll_d: np.ndarray
) -> np.ndarray:
    """Body angular rate (N, 3) of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` from the Euler-angle rates."""
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    return np.stack((roll_d - yaw_d * sp, pitch_d * cr + yaw_d * sr * cp, -pitch_d * sr + yaw_d * cr * cp), axis=-1)


def euler_zyx_to_matrix(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)`` for (N,) angles [rad] -> (N, 3, 3)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    return np.stack(
        (
            np.stack((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr), -1),
            np.stack((sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr), -1),
            np.stack((-sp, cp * sr, cp * cr), -1),
        ),
        -2,
    )


class VehicleTrajectory:
    """A seeded, smooth street drive of the IMU body; ``state(t_s)`` gives exact kinematics.

    Args:
        seed: random seed of the motion parameters.
        duration_s: length of the drive [s] (used to keep the yaw rate within ``max_yaw_rate``).
        lane_y: lateral position of the lane centre in the street frame [m] (right lane < 0).
        max_lateral_m: bound on the meander's excursion from the lane centre [m].
        max_yaw_rate: bound on |yaw rate| over the drive [rad/s] (KITTI turns reach ~0.3).
        speed_range: (min, max) forward speed [m/s].
    """

    def __init__(
        self,
        seed: int,
        duration_s: float,
        lane_y: float = -1.8,
        max_lateral_m: float = 1.5,
        max_yaw_rate: float = 0.3,
        speed_range: tuple[float, float] = (5.0, 15.0),
    ) -> None:
        if duration_s <= 0:
            raise SynthError(f"drive duration must be positive, got {duration_s} s: pass --frames >= 3")
        rng = np.random.default_rng([seed, 7001])
        lo, hi = speed_range[0] + 0.5, speed_range[1] - 1.0
        self.u0 = float(rng.uniform(lo + 3.0, hi - 3.0))
        room = min(self.u0 - lo, hi - self.u0)
        b = np.array([rng.uniform(0.5, 0.75), rng.uniform(0.15, 0.25)]) * room
        w = 2 * np.pi / np.array([rng.uniform(9.0, 18.0), rng.uniform(3.5, 7.0)])
        self.speed = Sinusoids(b, w, rng.uniform(0, 2 * np.pi, 2))  # u(t) - u0
        k = 2 * np.pi / np.array([rng.uniform(90.0, 160.0), rng.uniform(30.0, 55.0)])
        a = np.array([rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.9)])
        a *= min(1.0, max_lateral_m / a.sum())
        self.lane_y = lane_y
        self.lateral = Sinusoids(a, k, rng.uniform(0, 2 * np.pi, 2))
        self.heave, self.pitch_osc, self.roll_osc = body_oscillations(rng)
        self.dive_rad_per_mps2 = float(np.deg2rad(0.25))  # nose dips ~0.25 deg per m/s^2 of braking
        # Keep |yaw rate| <= max_yaw_rate by scaling the meander amplitude (yaw rate is ~linear in it).
        t = np.linspace(0.0, duration_s, max(200, int(duration_s * 200)))
        peak = float(np.abs(self._yaw_rate(t)).max())
        if peak > max_yaw_rate:
            self.lateral = Sinusoids(self.lateral.amp * (0.98 * max_yaw_rate / peak), k, self.lateral.phase)

    # -- planar motion ---------------------------------------------------------------------------
    def _x(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """X, X', X'' (N,) each."""
        s = self.speed
        x = self.u0 * t - (s.amp / s.freq * (np.cos(np.multiply.outer(t, s.freq) + s.phase) - np.cos(s.phase))).sum(-1)
        return x, self.u0 + s.d(t, 0), s.d(t, 1)

    def _y(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Y, Y', Y'' and X', X'' (N,) each (chain rule through X(t))."""
        x, xd, xdd = self._x(t)
        f0, f1, f2 = (self.lateral.d(x, n) for n in range(3))
        return self.lane_y + f0, f1 * xd, f2 * xd**2 + f1 * xdd, xd, xdd

    def _yaw_rate(self, t: np.ndarray) -> np.ndarray:
        _, yd, ydd, xd, xdd = self._y(t)
        return (xd * ydd - yd * xdd) / (xd**2 + yd**2)

    def state(self, t_s: np.ndarray | float) -> TrajectoryState:
        """Exact kinematics of the IMU body at ``t_s`` (N,) float64 seconds from the drive start."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        x, xd, xdd = self._x(t)
        y, yd, ydd, _, _ = self._y(t)
        z = IMU_HEIGHT_M + self.heave.d(t, 0)
        zd, zdd = self.heave.d(t, 1), self.heave.d(t, 2)
        yaw = np.arctan2(yd, xd)
        yaw_d = (xd * ydd - yd * xdd) / (xd**2 + yd**2)
        # Squat/dive: braking (u' < 0) pitches the nose down (positive pitch about y-left).
        pitch = self.pitch_osc.d(t, 0) - self.dive_rad_per_mps2 * self.speed.d(t, 1)
        pitch_d = self.pitch_osc.d(t, 1) - self.dive_rad_per_mps2 * self.speed.d(t, 2)
        roll, roll_d = self.roll_osc.d(t, 0), self.roll_osc.d(t, 1)
        return TrajectoryState(
            t_s=t,
            R_wb=euler_zyx_to_matrix(yaw, pitch, roll),
            p_wb=np.stack((x, y, z), -1),
            v_w=np.stack((xd, yd, zd), -1),
            a_w=np.stack((xdd, ydd, zdd), -1),
            omega_b=_euler_body_rate(yaw_d, pitch, pitch_d, roll, roll_d),
        )

    def x_range(self, duration_s: float) -> tuple[float, float]:
        """Street-frame x covered by the drive [m] (min, max)."""
        x, _, _ = self._x(np.linspace(0.0, duration_s, 512))
        return float(x.min()), float(x.max())


def pose_matrix(state: TrajectoryState, i: int) -> np.ndarray:
    """``T_wb (4, 4)`` of sample ``i`` of a :class:`TrajectoryState`."""
    T_wb = np.eye(4)
    T_wb[:3, :3] = state.R_wb[i]
    T_wb[:3, 3] = state.p_wb[i]
    return T_wb


SLIP_MOUNT_YAW_DEG = (0.2, 0.7)
"""|Mounting yaw| range [deg] of :class:`SideSlipTrajectory` (sign drawn too). KITTI 2011_09_26_drive_0001's
OXTS reads a steady sideways velocity of -0.073 m/s at 9.7 m/s, a 0.43 deg yaw (``benchmarks.oxts_lateral``)."""
SLIP_ANGLE_DEG = (0.2, 0.35)
"""Amplitude range [deg] of each of the two slow slip sinusoids: ~0.28 deg RMS in all, the 0.047 m/s of
sideways velocity variation that drive shows at 9.7 m/s."""


class SideSlipTrajectory:
    """A vehicle trajectory whose body does not point exactly along its velocity (``synth --side-slip``).

    The path (position, velocity, acceleration) is the wrapped trajectory's; the attitude is turned about
    the body's z (up) axis by a slip angle ``beta(t) = beta_0 + sum_i A_i sin(w_i t + phi_i)``:
    ``R_wb' = R_wb Rz(beta)``, so the body's sideways velocity is ``-|v_xy| sin(beta)`` and the body rate
    ``omega' = Rz(beta)^T omega + beta' e_z`` (exact: the IMU stays consistent). ``beta_0`` is the
    steady yaw between the IMU/base_link axes and the direction of travel that a real mounting has;
    the sinusoids (periods 3-10 s) are the slowly varying slip of tyres, camber and steering. Both are
    drawn from their own stream (``[seed, 7010]``): every other draw of a seeded drive is unchanged.
    The figures come from a real car (:data:`SLIP_MOUNT_YAW_DEG`, :data:`SLIP_ANGLE_DEG`).
    """

    def __init__(self, body: Any, seed: int) -> None:
        self.body = body
        rng = np.random.default_rng([seed, 7010])
        self.beta0 = float(np.deg2rad(rng.uniform(*SLIP_MOUNT_YAW_DEG)) * rng.choice((-1.0, 1.0)))
        self.slip = Sinusoids(np.deg2rad(rng.uniform(*SLIP_ANGLE_DEG, 2)), 2 * np.pi / rng.uniform(3.0, 10.0, 2),
                              rng.uniform(0, 2 * np.pi, 2))

    def __getattr__(self, name: str) -> Any:  # turns, x_range, ... of the wrapped trajectory
        if name == "body":  # not set yet (e.g. while unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.body, name)

    def beta(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Slip angle [rad] and its rate [rad/s] at ``t_s`` (N,)."""
        return self.beta0 + self.slip.d(t_s, 0), self.slip.d(t_s, 1)

    def state(self, t_s: np.ndarray | float) -> TrajectoryState:
        """The wrapped state with the attitude turned by the slip angle (class docstring)."""
        st = self.body.state(t_s)
        beta, beta_d = self.beta(st.t_s)
        c, s = np.cos(beta), np.sin(beta)
        zero, one = np.zeros_like(beta), np.ones_like(beta)
        Rz = np.stack((np.stack((c, -s, zero), -1), np.stack((s, c, zero), -1), np.stack((zero, zero, one), -1)), -2)
        omega = np.einsum("nji,nj->ni", Rz, st.omega_b)  # Rz^T omega
        omega[:, 2] += beta_d
        return TrajectoryState(t_s=st.t_s, R_wb=st.R_wb @ Rz, p_wb=st.p_wb, v_w=st.v_w, a_w=st.a_w, omega_b=omega)
