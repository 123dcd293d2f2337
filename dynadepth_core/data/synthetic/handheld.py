"""Handheld / drone-like 6-DoF camera motion (``dynadepth synth --motion handheld``), EuRoC-like.

A pedestrian base path (:class:`~.city.RouteTrajectory` with ``walk=True``: 1.0-1.5 m/s, corners
at 0.3-0.5 rad/s in the randomized worlds, straight along the street in the default world) plus,
per seed from ``numpy.random.default_rng([seed, 7005])``:

* gait: vertical bob at the step frequency 1.6-2.1 Hz, 2-4 cm (2-7 m/s^2), forward surge at the
  step frequency 1-2.5 cm, lateral sway at half the step frequency 2-4 cm;
* hand/head rotations about all three axes: two sinusoids per axis (periods 1.5-5 s for yaw,
  1-3 s for pitch and roll) plus a 3-6 Hz hand tremor of 0.003-0.01 rad, scaled so that the axis'
  peak rate over the drive is a drawn 0.5-1.0 rad/s, then capped to excursions of at most 0.6 rad
  (yaw, look-around), 0.15 rad (pitch: wide images have a small vertical field of view) and 0.2 rad
  (roll) (the cap can lower the peak rate); the walking turns add up to 0.5 rad/s about the
  vertical;
* camera height: the drawn height (or 1.3-1.8 m in the default world) plus a slow 0.1-0.3 m
  variation at 0.03-0.1 Hz.

Attitude ``R_wb = Rz(heading + yaw(t)) Ry(pitch(t)) Rx(roll(t))``; every derivative is closed form, so
:meth:`HandheldTrajectory.state` is exact and the simulated IMU is consistent with the rendered
poses. The IMU is 3 cm below the camera (:data:`HANDHELD_P_BC_M`), as on a phone or a small rig.

``--motion drone`` (:data:`DRONE`) is the same model with a multicopter's excursions instead of a
gait (EuRoC MAV-like): the base path at 1.0-1.5 m/s, then per seed from ``default_rng([seed, 7007])``
a lateral weave of 0.4-1.0 m at 0.15-0.35 Hz, a vertical one of 0.2-0.5 m at 0.1-0.3 Hz, a surge of
0.2-0.5 m at 0.1-0.25 Hz and a 0.2-0.5 m height change at 0.03-0.08 Hz (accelerations up to ~5 m/s^2
across the path), body rates 0.3-0.6 rad/s peak, excursions capped at 0.5 / 0.1 / 0.15 rad, flying
1.5-3 m high. A weave of tens of centimetres gives the pose net parallax it can see (the gait's 2-4 cm
sway at 5-20 m is ~1 px at 320 px), so the visual-inertial scale is observable from images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynadepth_core.data.synthetic.city import RouteTrajectory
from dynadepth_core.data.synthetic.trajectory import Sinusoids, _euler_body_rate, euler_zyx_to_matrix
from dynadepth_core.imu.types import TrajectoryState

HANDHELD_P_BC_M = (0.04, -0.02, 0.03)
"""Camera centre in the IMU frame for handheld motion [m]."""
RATE_RANGE = (0.5, 1.0)
"""Peak body rate per axis over a drive [rad/s]."""
AMP_RANGES_RAD = ((0.15, 0.45), (0.05, 0.12), (0.05, 0.12))
PERIODS_S = ((1.5, 5.0), (1.0, 3.0), (1.0, 3.0))
"""Periods of the two slow sinusoids of yaw, pitch and roll [s]."""
"""Amplitudes of the two slow sinusoids of yaw (look-around), pitch and roll [rad] before scaling."""
ANGLE_CAPS_RAD = (0.6, 0.15, 0.2)
"""Largest excursion of yaw, pitch and roll from the walking direction / level [rad]."""




@dataclass(frozen=True)
class ExcursionProfile:
    """Ranges of the translational excursions and rotations of :class:`HandheldTrajectory`.

    Amplitudes [m] and frequencies [Hz] as (low, high) ranges drawn per seed; ``gait`` ties bob and
    surge to one step frequency (``gait_hz``) and the sway to half of it (a walk); otherwise each has its
    own range (a drone's weave). ``rate_range``/``angle_caps_rad`` bound the rotations (yaw, pitch, roll).
    """

    name: str
    rng_stream: int
    gait: bool
    gait_hz: tuple[float, float]
    bob_m: tuple[float, float]
    bob_hz: tuple[float, float]
    height_var_m: tuple[float, float]
    height_var_hz: tuple[float, float]
    surge_m: tuple[float, float]
    surge_hz: tuple[float, float]
    sway_m: tuple[float, float]
    sway_hz: tuple[float, float]
    rate_range: tuple[float, float]
    angle_caps_rad: tuple[float, float, float]
    height_m: tuple[float, float]
    """Camera height range in the default world [m]."""
    mount_height_map: tuple[float, float]
    """(offset, slope): camera height ``offset + slope (h - 1)`` from a randomized world's mount height h
    (1.0-2.2 m) [m]."""


HANDHELD = ExcursionProfile(
    name="handheld", rng_stream=7005, gait=True, gait_hz=(1.6, 2.1),
    bob_m=(0.02, 0.04), bob_hz=(0.0, 0.0), height_var_m=(0.1, 0.3), height_var_hz=(0.03, 0.1),
    surge_m=(0.01, 0.025), surge_hz=(0.0, 0.0), sway_m=(0.02, 0.04), sway_hz=(0.0, 0.0),
    rate_range=RATE_RANGE, angle_caps_rad=ANGLE_CAPS_RAD, height_m=(1.3, 1.8), mount_height_map=(1.2, 0.5),
)
"""A person walking with a phone or a small rig (the ``*_hz`` of bob, surge and sway follow the gait)."""
DRONE = ExcursionProfile(
    name="drone", rng_stream=7007, gait=False, gait_hz=(0.0, 0.0),
    bob_m=(0.2, 0.5), bob_hz=(0.1, 0.3), height_var_m=(0.2, 0.5), height_var_hz=(0.03, 0.08),
    surge_m=(0.2, 0.5), surge_hz=(0.1, 0.25), sway_m=(0.4, 1.0), sway_hz=(0.15, 0.35),
    rate_range=(0.3, 0.6), angle_caps_rad=(0.5, 0.1, 0.15), height_m=(1.5, 3.0), mount_height_map=(1.5, 1.25),
)
"""A multicopter weaving along the path (EuRoC MAV-like excursions)."""
PROFILES = {p.name: p for p in (HANDHELD, DRONE)}


def _excursion(
    rng: np.random.Generator, amp: tuple[float, float], freq: float | tuple[float, float], phase: float
) -> Sinusoids:
    """One sinusoid: amplitude drawn from ``amp`` [m], then (for a range) the frequency from ``freq`` [Hz];
    a float ``freq`` is an angular frequency already drawn [rad/s]."""
    a = float(rng.uniform(*amp))
    w = float(freq) if isinstance(freq, float) else 2 * np.pi * float(rng.uniform(*freq))
    return Sinusoids(np.array([a]), np.array([w]), np.array([phase]))


class HandheldTrajectory:
    """A walk (or a drone's flight) with 6-DoF motion on top of ``base`` (a walking :class:`RouteTrajectory`).

    ``profile``: :data:`HANDHELD` (default, gait and hand motion) or :data:`DRONE` (a weave of tens of
    centimetres). The handheld profile's draws are those of the first version (same drives per seed).
    """

    def __init__(
        self, base: RouteTrajectory, seed: int, duration_s: float, profile: ExcursionProfile = HANDHELD
    ) -> None:
        rng = np.random.default_rng([seed, profile.rng_stream])
        self.base = base
        self.turns = base.turns
        self.profile = profile
        # a gait ties bob and surge to the step frequency and the sway to half of it
        step_w = 2 * np.pi * float(rng.uniform(*profile.gait_hz)) if profile.gait else 0.0
        ph = rng.uniform(0, 2 * np.pi, 4)
        freqs: tuple[float | tuple[float, float], ...] = (
            (step_w, step_w, step_w / 2) if profile.gait else (profile.bob_hz, profile.surge_hz, profile.sway_hz)
        )
        self.bob = _excursion(rng, profile.bob_m, freqs[0], ph[0])
        self.height_var = _excursion(rng, profile.height_var_m, profile.height_var_hz, ph[1])
        self.surge = _excursion(rng, profile.surge_m, freqs[1], ph[2])
        self.sway = _excursion(rng, profile.sway_m, freqs[2], ph[3])
        t = np.linspace(0.0, duration_s, max(400, int(duration_s * 400)))
        axes = []
        for (amp_lo, amp_hi), (p_lo, p_hi), cap in zip(AMP_RANGES_RAD, PERIODS_S, profile.angle_caps_rad, strict=True):
            amp = np.concatenate((rng.uniform(amp_lo, amp_hi, 2), rng.uniform(0.003, 0.01, 1)))
            freq = 2 * np.pi / np.concatenate((rng.uniform(p_lo, p_hi, 2), 1.0 / rng.uniform(3.0, 6.0, 1)))
            s = Sinusoids(amp, freq, rng.uniform(0, 2 * np.pi, 3))
            peak = float(np.abs(s.d(t, 1)).max())
            amp = amp * (float(rng.uniform(*profile.rate_range)) / peak)
            amp = amp * min(1.0, cap / float(amp.sum()))  # bounded angles (may lower the peak rate)
            axes.append(Sinusoids(amp, freq, s.phase))
        self.yaw, self.pitch, self.roll = axes

    def state(self, t_s: np.ndarray | float) -> TrajectoryState:
        """Exact kinematics of the IMU body at ``t_s`` (N,) [s] in the street frame."""
        b = self.base.state(t_s)
        t = b.t_s
        th, thd, _ = self.base._heading(t)
        c, s = np.cos(th), np.sin(th)
        # Gait offsets: surge/sway along/across the walking direction, bob + height change vertical.
        off = np.stack(
            (
                c * self.surge.d(t, 0) - s * self.sway.d(t, 0),
                s * self.surge.d(t, 0) + c * self.sway.d(t, 0),
                self.bob.d(t, 0) + self.height_var.d(t, 0),
            ),
            -1,
        )
        v_off, a_off = self._offset_derivs(t, th, thd)
        yaw = th + self.yaw.d(t, 0)
        yaw_d = thd + self.yaw.d(t, 1)
        pitch, pitch_d = self.pitch.d(t, 0), self.pitch.d(t, 1)
        roll, roll_d = self.roll.d(t, 0), self.roll.d(t, 1)
        return TrajectoryState(
            t_s=t,
            R_wb=euler_zyx_to_matrix(yaw, pitch, roll),
            p_wb=b.p_wb + off,
            v_w=b.v_w + v_off,
            a_w=b.a_w + a_off,
            omega_b=_euler_body_rate(yaw_d, pitch, pitch_d, roll, roll_d),
        )

    def _offset_derivs(self, t: np.ndarray, th: np.ndarray, thd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First and second time derivatives (N, 3) of the gait offsets (chain rule through heading)."""
        _, _, thdd = self.base._heading(t)
        c, s = np.cos(th), np.sin(th)
        f0, f1, f2 = (self.surge.d(t, k) for k in range(3))
        l0, l1, l2 = (self.sway.d(t, k) for k in range(3))

        # o = R(th) [f, l]; o' = R [f', l'] + th' R' [f, l]; R' = R J with J = [[0, -1], [1, 0]].
        # In components: R [a, b] = (c a - s b, s a + c b); R J [a, b] = R [-b, a].
        def rot(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return c * a - s * b, s * a + c * b

        vx1, vy1 = rot(f1, l1)
        vx2, vy2 = rot(-l0, f0)
        vx, vy = vx1 + thd * vx2, vy1 + thd * vy2
        # o'' = R [f'', l''] + 2 th' R J [f', l'] + th'' R J [f, l] + th'^2 R J J [f, l]  (J J = -I)
        ax1, ay1 = rot(f2, l2)
        ax2, ay2 = rot(-l1, f1)
        ax3, ay3 = rot(-l0, f0)
        ax4, ay4 = rot(-f0, -l0)
        ax = ax1 + 2 * thd * ax2 + thdd * ax3 + thd**2 * ax4
        ay = ay1 + 2 * thd * ay2 + thdd * ay3 + thd**2 * ay4
        vz = self.bob.d(t, 1) + self.height_var.d(t, 1)
        az = self.bob.d(t, 2) + self.height_var.d(t, 2)
        return np.stack((vx, vy, vz), -1), np.stack((ax, ay, az), -1)

    def x_range(self, duration_s: float) -> tuple[float, float]:
        """Street-frame x covered by the walk [m] (min, max)."""
        x = self.state(np.linspace(0.0, duration_s, 256)).p_wb[:, 0]
        return float(x.min()), float(x.max())
