"""The randomized street network: a route with real turns and a city built around it.

Used by ``--world randomized`` and ``--world heldout`` (:mod:`.randomize` draws the settings).

Route (:class:`RouteTrajectory`): the ego vehicle drives straight segments along the street axes
(x or y) joined by 90-degree turns at junctions. Heading ``theta(t) = sum_i s_i (pi/2) S((t - t_i)
/ T_i)`` with the C2 "smootherstep" ``S(x) = 6x^5 - 15x^4 + 10x^3`` (exactly 0 before and 1 after
the turn, so the straight segments are exactly axis-aligned). The peak yaw rate of a turn is
``1.875 (pi/2) / T_i``; it is drawn in 0.30-0.50 rad/s and lowered where needed so that the
peak lateral acceleration ``u * yaw_rate`` stays within a drawn 2.0-3.0 m/s^2. The speed
``u(t)`` cruises at 7-13 m/s with a small oscillation, brakes (1.0-2.5 m/s^2) to 4.5-7.5 m/s
before a turn and accelerates after it. Position is the integral of ``u (cos theta, sin theta)``,
evaluated by 8-point Gauss-Legendre quadrature from a 0.05 s grid (error ~1e-12 m), so velocity,
acceleration and body rate are exact closed forms and the IMU is consistent with the rendered
poses. Heave, pitch (oscillation + squat/dive) and roll (oscillation + 0.4-0.8 deg per m/s^2 of
lateral acceleration, leaning out of the turn) as in :mod:`.trajectory`.

City (:func:`generate_city`): one road per straight segment of the route (its centreline such that
the ego car keeps to the right driving lane), extended past the junctions, plus cross streets; a
junction square of asphalt covers the swept area of every turn. Along every road: kerb/sidewalk
slabs (cut at crossings), two rows of buildings with set-backs and gaps, parked vehicles of six
shapes (hatchback, sedan, SUV, van, truck, bus), stopped vehicles in the driving lanes (oncoming, at
junctions and ahead beyond the junctions the ego car turns at), lamp poles, signs, bins, bollards,
fences, walls, hedges and trees. Anything within the ego car's swept corridor is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dynadepth_core.data.synthetic.errors import SynthError
from dynadepth_core.data.synthetic.randomize import Look, WorldParams, facade_color, sample_world, vehicle_color
from dynadepth_core.data.synthetic.trajectory import (
    IMU_HEIGHT_M,
    SideSlipTrajectory,
    Sinusoids,
    _euler_body_rate,
    body_oscillations,
    euler_zyx_to_matrix,
)
from dynadepth_core.data.synthetic.world import (
    CAR_BODY,
    CAR_GLASS,
    FACADE,
    FENCE,
    FOLIAGE,
    HEDGE,
    PARKING_LANE_M,
    POLE,
    SIDEWALK,
    SIGN,
    TRUNK,
    TYRE,
    WALL,
    Scene,
    Style,
    _Builder,
)
from dynadepth_core.imu.types import TrajectoryState

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
GRID_DT_S = 0.05
YAW_RATE_MAX = 0.5
LAT_ACC_MAX = 3.0


def _smoothstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S(x), S'(x), S''(x) of the C2 smootherstep, clamped outside [0, 1]."""
    c = np.clip(x, 0.0, 1.0)
    inside = (x > 0.0) & (x < 1.0)
    s = c**3 * (c * (6 * c - 15) + 10)
    d1 = np.where(inside, 30 * c**2 * (c - 1) ** 2, 0.0)
    d2 = np.where(inside, 60 * c * (2 * c - 1) * (c - 1), 0.0)
    return s, d1, d2


@dataclass(frozen=True)
class Turn:
    """A 90-degree turn: starts at ``t0_s``, lasts ``dur_s``, ``sign`` +1 left / -1 right."""

    t0_s: float
    dur_s: float
    sign: float
    speed_mps: float  # speed held through the turn
    brake_s: float  # length of the speed ramps before/after


class RouteTrajectory:
    """A seeded drive with junction turns; ``state(t_s)`` gives exact kinematics (see module doc).

    Args:
        seed: random seed of the route.
        duration_s: length of the drive [s] (turns are scheduled inside it).
        lane_y: lateral start position [m] (the right driving lane of the first road).
    """

    def __init__(
        self,
        seed: int,
        duration_s: float,
        lane_y: float,
        walk: bool = False,
        with_turns: bool = True,
        height_m: float = IMU_HEIGHT_M,
    ) -> None:
        if duration_s <= 0:
            raise SynthError(f"drive duration must be positive, got {duration_s} s: pass --frames >= 3")
        self.duration_s = duration_s
        self.lane_y = lane_y
        self.height_m = height_m
        if walk:
            self._init_walk(seed, duration_s, with_turns)
        else:
            self._init_vehicle(seed, duration_s)
        # Position grid: cumulative Gauss-Legendre integral of the planar velocity.
        self.t_lo = -12.0
        n = int(np.ceil((duration_s + 14.0) / GRID_DT_S)) + 1
        self.grid_t = self.t_lo + GRID_DT_S * np.arange(n)
        steps = self._integrate(self.grid_t[:-1], np.full(n - 1, GRID_DT_S))
        p = np.concatenate((np.zeros((1, 2)), np.cumsum(steps, 0)), 0)
        p0 = self._interp(np.zeros(1), self.grid_t, p)
        self.grid_p = p - p0 + np.array([0.0, lane_y])

    def _init_walk(self, seed: int, duration_s: float, with_turns: bool) -> None:
        """A pedestrian's base path: 1.0-1.5 m/s, corners taken at walking speed (peak yaw rate
        0.3-0.5 rad/s), no body motion (the handheld motion adds it)."""
        rng = np.random.default_rng([seed, 7004])
        self.u_cruise = float(rng.uniform(1.0, 1.5))
        self.speed_osc = Sinusoids(
            rng.uniform(0.03, 0.1, 2), 2 * np.pi / rng.uniform(3.0, 8.0, 2), rng.uniform(0, 6.3, 2)
        )
        turns: list[Turn] = []
        t = float(rng.uniform(-10.0, 3.0))
        while with_turns:
            dur = 1.875 * (np.pi / 2) / float(rng.uniform(0.30, YAW_RATE_MAX))
            if t + dur > duration_s + 1.5:
                break
            turns.append(Turn(t, float(dur), 1.0 if rng.random() < 0.5 else -1.0, self.u_cruise, 1.0))
            t = t + dur + float(rng.uniform(3.0, 10.0))
        self.turns = tuple(turns)
        zero = Sinusoids(np.zeros(1), np.ones(1), np.zeros(1))
        self.heave = self.pitch_osc = self.roll_osc = zero
        self.dive_rad_per_mps2 = 0.0
        self.lean_rad_per_mps2 = 0.0

    def _init_vehicle(self, seed: int, duration_s: float) -> None:
        rng = np.random.default_rng([seed, 7002])
        self.u_cruise = float(rng.uniform(7.0, 13.0))
        osc_amp = rng.uniform(0.15, 0.4, 2)
        self.speed_osc = Sinusoids(osc_amp, 2 * np.pi / rng.uniform(4.0, 12.0, 2), rng.uniform(0, 6.3, 2))
        turns: list[Turn] = []
        t = float(rng.uniform(-10.0, 3.0))  # the route starts before the drive: it may begin mid-turn
        while True:
            u_t = float(min(self.u_cruise - 0.5, rng.uniform(4.5, 7.5)))
            a_long = float(rng.uniform(1.0, 2.5))
            brake = 1.875 * (self.u_cruise - u_t) / a_long
            yaw_p = float(rng.uniform(0.30, YAW_RATE_MAX))
            lat_p = float(rng.uniform(2.0, LAT_ACC_MAX))
            u_max = u_t + float(osc_amp.sum())
            yaw_p = min(yaw_p, 0.98 * lat_p / u_max)
            dur = 1.875 * (np.pi / 2) / yaw_p
            t0 = t + brake
            if t0 + dur > duration_s + 1.5:
                break
            turns.append(Turn(t0, float(dur), 1.0 if rng.random() < 0.5 else -1.0, u_t, brake))
            t = t0 + dur + brake + float(rng.uniform(1.0, 6.0))
        self.turns = tuple(turns)
        self.heave, self.pitch_osc, self.roll_osc = body_oscillations(rng)
        self.dive_rad_per_mps2 = float(np.deg2rad(0.25))
        self.lean_rad_per_mps2 = float(np.deg2rad(rng.uniform(0.4, 0.8)))

    # -- speed and heading ----------------------------------------------------------------------
    def _speed(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """u, u', u'' (N,) each."""
        u = self.u_cruise + self.speed_osc.d(t, 0)
        ud = self.speed_osc.d(t, 1)
        udd = self.speed_osc.d(t, 2)
        for tr in self.turns:
            du = self.u_cruise - tr.speed_mps
            for start, sgn in ((tr.t0_s - tr.brake_s, -1.0), (tr.t0_s + tr.dur_s, 1.0)):
                s, s1, s2 = _smoothstep((t - start) / tr.brake_s)
                u = u + sgn * du * s
                ud = ud + sgn * du * s1 / tr.brake_s
                udd = udd + sgn * du * s2 / tr.brake_s**2
        return u, ud, udd

    def _heading(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """theta, theta', theta'' (N,) each."""
        th, thd, thdd = np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)
        for tr in self.turns:
            s, s1, s2 = _smoothstep((t - tr.t0_s) / tr.dur_s)
            a = tr.sign * np.pi / 2
            th = th + a * s
            thd = thd + a * s1 / tr.dur_s
            thdd = thdd + a * s2 / tr.dur_s**2
        return th, thd, thdd

    def _vel_xy(self, t: np.ndarray) -> np.ndarray:
        u, _, _ = self._speed(t)
        th, _, _ = self._heading(t)
        return np.stack((u * np.cos(th), u * np.sin(th)), -1)

    def _integrate(self, a: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Integral of the planar velocity over [a, a + h] (N,) -> (N, 2)."""
        tt = a[:, None] + 0.5 * h[:, None] * (_GL_X[None, :] + 1.0)
        v = self._vel_xy(tt.reshape(-1)).reshape((*tt.shape, 2))
        return 0.5 * h[:, None] * (v * _GL_W[None, :, None]).sum(1)

    def _interp(self, t: np.ndarray, grid_t: np.ndarray, grid_p: np.ndarray) -> np.ndarray:
        k = np.clip(np.floor((t - self.t_lo) / GRID_DT_S).astype(np.int64), 0, len(grid_t) - 2)
        return grid_p[k] + self._integrate(grid_t[k], t - grid_t[k])

    def state(self, t_s: np.ndarray | float) -> TrajectoryState:
        """Exact kinematics of the IMU body at ``t_s`` (N,) float64 seconds from the drive start."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        if t.min() < self.t_lo or t.max() > self.grid_t[-1]:
            raise SynthError(f"route time {t.min():.2f}..{t.max():.2f} s outside the generated drive")
        xy = self._interp(t, self.grid_t, self.grid_p)
        u, ud, udd = self._speed(t)
        th, thd, thdd = self._heading(t)
        c, s = np.cos(th), np.sin(th)
        z = self.height_m + self.heave.d(t, 0)
        a_lat = u * thd
        a_lat_d = ud * thd + u * thdd
        pitch = self.pitch_osc.d(t, 0) - self.dive_rad_per_mps2 * ud
        pitch_d = self.pitch_osc.d(t, 1) - self.dive_rad_per_mps2 * udd
        roll = self.roll_osc.d(t, 0) + self.lean_rad_per_mps2 * a_lat
        roll_d = self.roll_osc.d(t, 1) + self.lean_rad_per_mps2 * a_lat_d
        return TrajectoryState(
            t_s=t,
            R_wb=euler_zyx_to_matrix(th, pitch, roll),
            p_wb=np.stack((xy[:, 0], xy[:, 1], z), -1),
            v_w=np.stack((u * c, u * s, self.heave.d(t, 1)), -1),
            a_w=np.stack((ud * c - a_lat * s, ud * s + a_lat * c, self.heave.d(t, 2)), -1),
            omega_b=_euler_body_rate(thd, pitch, pitch_d, roll, roll_d),
        )

    def segments(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """Straight parts: (heading index k, theta = k pi/2; start xy (2,); end xy (2,))."""
        bounds = [self.t_lo] + [x for tr in self.turns for x in (tr.t0_s, tr.t0_s + tr.dur_s)] + [self.grid_t[-1]]
        out = []
        k = 0
        for i in range(0, len(bounds), 2):
            a, b = bounds[i], bounds[i + 1]
            pa = self._interp(np.array([a]), self.grid_t, self.grid_p)[0]
            pb = self._interp(np.array([b]), self.grid_t, self.grid_p)[0]
            out.append((k, pa, pb))
            if i // 2 < len(self.turns):
                k += int(self.turns[i // 2].sign)
        return out

    def path_xy(self, step_s: float = 0.05) -> np.ndarray:
        """Planar path samples (M, 2) over the whole generated time span."""
        return self._interp(np.arange(self.t_lo, self.grid_t[-1], step_s), self.grid_t, self.grid_p)

    def turn_boxes(self, margin: float) -> list[tuple[float, float, float, float]]:
        """xy boxes (xmin, xmax, ymin, ymax) around the path of each turn, grown by ``margin``."""
        out = []
        for tr in self.turns:
            xy = self._interp(np.linspace(tr.t0_s, tr.t0_s + tr.dur_s, 64), self.grid_t, self.grid_p)
            lo, hi = xy.min(0) - margin, xy.max(0) + margin
            out.append((float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])))
        return out


class GradedTrajectory:
    """A route on a street plane tilted against gravity: ``state`` in the gravity-aligned world
    ``w`` (``p_w = R_ws p_s``); the scene and the route live in the street frame ``s``."""

    def __init__(self, route: Any, R_ws: np.ndarray) -> None:
        self.route, self.R_ws = route, np.asarray(R_ws, dtype=np.float64)
        self.turns = route.turns

    def state(self, t_s: np.ndarray | float) -> TrajectoryState:
        """Exact kinematics of the IMU body in ``w`` at ``t_s`` (N,) [s]."""
        st = self.route.state(t_s)
        R = self.R_ws
        return TrajectoryState(
            t_s=st.t_s,
            R_wb=np.einsum("ij,njk->nik", R, st.R_wb),
            p_wb=st.p_wb @ R.T,
            v_w=st.v_w @ R.T,
            a_w=st.a_w @ R.T,
            omega_b=st.omega_b,
        )


@dataclass(frozen=True)
class Road:
    """An axis-aligned road: ``axis`` 0 runs along x (cross coordinate y), 1 along y."""

    axis: int
    centre: float
    lo: float
    hi: float
    half: float
    markings: bool = True
    busy: tuple[float, float] | None = None  # along interval with vehicles/furniture (None: all of it)

    def rect(self, grow: float = 0.0) -> tuple[float, float, float, float]:
        """xy box (xmin, xmax, ymin, ymax), grown by ``grow`` across the road only."""
        a0, a1 = self.lo, self.hi
        c0, c1 = self.centre - self.half - grow, self.centre + self.half + grow
        return (a0, a1, c0, c1) if self.axis == 0 else (c0, c1, a0, a1)


def _to_xy(axis: int, a0: float, a1: float, c0: float, c1: float) -> tuple[float, float, float, float]:
    """(along, across) interval box -> xy box."""
    a_lo, a_hi = min(a0, a1), max(a0, a1)
    c_lo, c_hi = min(c0, c1), max(c0, c1)
    return (a_lo, a_hi, c_lo, c_hi) if axis == 0 else (c_lo, c_hi, a_lo, a_hi)


class _City:
    """Collects primitives with clearance checks against the route and the roads."""

    def __init__(self, path: np.ndarray, roads: list[Road], sidewalk: float, look: Look) -> None:
        self.look = look
        self.boxes, self.cyls, self.sphs = _Builder(6), _Builder(5), _Builder(4)
        self.path = path[::4]  # ~0.2 s spacing is enough for a clearance test
        self.roads = roads
        self.corridors = np.array([r.rect(sidewalk + 0.3) for r in roads if r.markings] or np.zeros((0, 4)))
        self.asphalt = np.array([r.rect() for r in roads])

    def path_clear(self, box: tuple[float, float, float, float], clearance: float) -> bool:
        x0, x1, y0, y1 = box
        dx = np.maximum(np.maximum(x0 - self.path[:, 0], self.path[:, 0] - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - self.path[:, 1], self.path[:, 1] - y1), 0.0)
        return bool((dx * dx + dy * dy).min() > clearance * clearance)

    @staticmethod
    def _overlaps(box: tuple[float, float, float, float], rects: np.ndarray) -> bool:
        if len(rects) == 0:
            return False
        x0, x1, y0, y1 = box
        return bool(((rects[:, 0] < x1) & (rects[:, 1] > x0) & (rects[:, 2] < y1) & (rects[:, 3] > y0)).any())

    def off_street(self, box: tuple[float, float, float, float]) -> bool:
        """Clear of every road + sidewalk corridor (buildings, fences, walls)."""
        return not self._overlaps(box, self.corridors)

    def off_asphalt(self, box: tuple[float, float, float, float], own: int) -> bool:
        """Clear of every road's asphalt except road ``own`` (-1: none)."""
        rects = np.delete(self.asphalt, own, 0) if own >= 0 else self.asphalt
        return not self._overlaps(box, rects)


def _vehicle(
    city: _City,
    rng: np.random.Generator,
    axis: int,
    along: float,
    across: float,
    heading: float,
    big_prob: float,
    own_road: int,
) -> float:
    """A vehicle of a random shape centred at (along, across) of an ``axis`` road; returns its length
    (0 if it was dropped for clearance)."""
    r = rng.random()
    if r < big_prob * 0.5:
        kind = "truck"
    elif r < big_prob:
        kind = "bus" if rng.random() < 0.4 else "van"
    else:
        kind = ("hatch", "sedan", "sedan", "suv")[int(rng.integers(4))]
    dims = {
        "hatch": ((3.6, 4.1), (1.65, 1.8), (1.42, 1.55)),
        "sedan": ((4.2, 4.9), (1.75, 1.9), (1.38, 1.5)),
        "suv": ((4.4, 5.0), (1.85, 2.0), (1.65, 1.85)),
        "van": ((4.8, 5.9), (1.9, 2.05), (1.9, 2.5)),
        "truck": ((6.5, 9.5), (2.3, 2.5), (2.8, 3.6)),
        "bus": ((10.0, 12.5), (2.45, 2.55), (2.9, 3.2)),
    }[kind]
    L, Wd, Ht = (float(rng.uniform(*d)) for d in dims)
    hl, hw = L / 2, Wd / 2
    foot = _to_xy(axis, along - hl, along + hl, across - hw, across + hw)
    if not city.path_clear(foot, 1.3) or not city.off_asphalt(foot, own_road):
        return 0.0
    color = vehicle_color(rng)
    b = city.boxes
    rw = float(rng.uniform(0.3, 0.36)) * (1.4 if kind in ("truck", "bus") else 1.0)
    flag = 1.0 if axis == 1 else 0.0  # CAR_BODY param[1]: the vehicle runs along y

    def add(
        a0: float,
        a1: float,
        c0: float,
        c1: float,
        z0: float,
        z1: float,
        mat: int,
        col: tuple[float, float, float],
        par: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    ) -> None:
        b.add([*list(_to_xy(axis, a0, a1, c0, c1)), z0, z1], mat, col, par)

    add(
        along - hl + 0.5,
        along + hl - 0.5,
        across - hw + 0.15,
        across + hw - 0.15,
        0.12,
        0.34 + 0.3 * rw,
        TYRE,
        (0.05,) * 3,
    )
    # One box per axle (its side faces show the two tyres): fewer primitives than four wheels.
    for wa in (along - hl + 0.8 * rw / 0.33, along + hl - 0.8 * rw / 0.33):
        par = (1.0, rw, 0.0, 0.0) if axis == 0 else (0.0, rw, 0.0, 0.0)
        add(wa - rw, wa + rw, across - hw + 0.02, across + hw - 0.02, 0.0, 2 * rw, TYRE, (0.05,) * 3, par)
    z_body = 0.34 + 0.5 * rw
    if kind in ("truck", "bus", "van"):
        if kind == "truck":  # cab at the front, cargo box behind
            cab = float(rng.uniform(1.8, 2.3))
            front = along + heading * hl
            add(
                front - heading * cab,
                front,
                across - hw,
                across + hw,
                z_body,
                Ht * 0.8,
                CAR_BODY,
                color,
                (heading, flag, 0, 0),
            )
            add(
                front - heading * cab * 0.5,
                front,
                across - hw + 0.1,
                across + hw - 0.1,
                Ht * 0.8 - 0.9,
                Ht * 0.8,
                CAR_GLASS,
                color,
            )
            box_col = color
            if rng.random() >= 0.3:  # a white/grey cargo box (same draw order as before)
                grey = float(rng.uniform(0.6, 0.95))
                box_col = (grey, grey, grey)
            add(
                front - heading * (L - 0.1),
                front - heading * (cab + 0.3),
                across - hw,
                across + hw,
                z_body,
                Ht,
                CAR_BODY,
                box_col,
                (heading, flag, 0, 0),
            )
        else:  # bus / van: one tall body with a window band
            add(along - hl, along + hl, across - hw, across + hw, z_body, Ht, CAR_BODY, color, (heading, flag, 0, 0))
            add(
                along - hl + 0.3,
                along + hl - 0.3,
                across - hw - 0.02,
                across + hw + 0.02,
                Ht * 0.55,
                Ht * 0.85,
                CAR_GLASS,
                color,
            )
    else:
        add(
            along - hl,
            along + hl,
            across - hw,
            across + hw,
            z_body,
            float(rng.uniform(0.85, 1.0)) * Ht * 0.68,
            CAR_BODY,
            color,
            (heading, flag, 0, 0),
        )
        cab_back = along - hl * 0.55 + heading * 0.15 * hl
        cab_len = L * float(rng.uniform(0.45, 0.65 if kind != "hatch" else 0.75))
        add(cab_back, cab_back + cab_len, across - hw + 0.1, across + hw - 0.1, Ht * 0.62, Ht, CAR_GLASS, color)
    return L


def _roads_for_route(traj: RouteTrajectory, rng: np.random.Generator, params: WorldParams) -> list[Road]:
    lay = params.layout
    rh = lay.road_half_m
    lane_half = (rh - PARKING_LANE_M) / 2.0
    segs = traj.segments()
    roads: list[Road] = []
    for i, (k, pa, pb) in enumerate(segs):
        d = np.rint([np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)]).astype(int)
        axis = 0 if d[0] != 0 else 1
        if axis == 0:
            centre = float(pa[1] + lane_half * d[0])
            a_lo, a_hi = sorted((float(pa[0]), float(pb[0])))
        else:
            centre = float(pa[0] - lane_half * d[1])
            a_lo, a_hi = sorted((float(pa[1]), float(pb[1])))
        travel = int(d[axis])
        back = 80.0 if i == 0 else float(rng.uniform(25.0, 120.0))
        fwd = 260.0 if i == len(segs) - 1 else float(rng.uniform(20.0, 150.0))
        lo = a_lo - (back if travel > 0 else fwd)
        hi = a_hi + (fwd if travel > 0 else back)
        roads.append(Road(axis, centre, lo, hi, rh))
    # Cross streets along the route roads.
    for r in list(roads):
        a = r.lo + float(rng.uniform(30.0, 90.0))
        n = 0
        while a < r.hi - 30.0 and n < 3:
            half = float(rng.uniform(3.5, rh))
            ext = (float(rng.uniform(30.0, 110.0)), float(rng.uniform(30.0, 110.0)))
            roads.append(
                Road(1 - r.axis, a, r.centre - ext[0], r.centre + ext[1], half, busy=(r.centre - 45.0, r.centre + 45.0))
            )
            a += float(rng.uniform(70.0, 180.0))
            n += 1
    for x0, x1, y0, y1 in traj.turn_boxes(3.0):  # junction squares: asphalt, no markings
        roads.append(Road(0, 0.5 * (y0 + y1), x0, x1, 0.5 * (y1 - y0), markings=False))
    return roads


def generate_city(params: WorldParams, traj: RouteTrajectory) -> Scene:
    """The city around ``traj`` for the settings ``params`` (deterministic per seed)."""
    rng = np.random.default_rng([params.seed, 4243])
    lay, look = params.layout, params.look
    roads = _roads_for_route(traj, rng, params)
    path = traj.path_xy()
    city = _City(path, roads, lay.sidewalk_m, look)
    rh_main, sw = lay.road_half_m, lay.sidewalk_m
    h_lo, h_hi = lay.height_range_m
    for ri, road in enumerate(roads):
        if not road.markings:
            continue
        rh = road.half
        perp = [q for q in roads if q.axis != road.axis]
        for side in (1.0, -1.0):
            c_in = road.centre + side * rh
            c_out = road.centre + side * (rh + sw)
            # Sidewalk slabs, cut where a perpendicular road crosses them.
            cuts = sorted(
                (q.centre - q.half, q.centre + q.half)
                for q in perp
                if q.lo < max(c_in, c_out) and q.hi > min(c_in, c_out)
            )
            a = road.lo
            for lo_c, hi_c in [*cuts, (road.hi, road.hi)]:
                if lo_c > a + 0.5:
                    box = _to_xy(road.axis, a, min(lo_c, road.hi), c_in, c_out)
                    city.boxes.add([*list(box), 0.0, 0.15], SIDEWALK, (look.paving_albedo,) * 3, (-1e4, 0, 0, 0))
                a = max(a, hi_c)
            front = rh + sw
            # Buildings: front row and a taller back row.
            for back_row in (False, True):
                a = road.lo - (30.0 if back_row else 0.0)
                while a < road.hi + (30.0 if back_row else 0.0):
                    width = float(rng.uniform(8.0, 24.0)) * (1.6 if back_row else 1.0)
                    gap = float(rng.uniform(2.0, 8.0)) if rng.random() < lay.gap_prob else 0.0
                    height = min(float(rng.uniform(h_lo, h_hi)) * (1.4 if back_row else 1.0), h_hi)
                    setback = (
                        front
                        + float(rng.uniform(*lay.setback_range_m))
                        + (float(rng.uniform(18, 30)) if back_row else 0.0)
                    )
                    depth = float(rng.uniform(8.0, 16.0))
                    param = (
                        float(rng.uniform(2.8, 3.8)),
                        float(rng.uniform(2.0, 4.0)),
                        float(rng.random() < lay.brick_prob),
                        float(rng.random()),
                    )
                    color = facade_color(rng, look)
                    box = _to_xy(
                        road.axis, a, a + width, road.centre + side * setback, road.centre + side * (setback + depth)
                    )
                    if city.off_street(box) and city.path_clear(box, 2.5):
                        city.boxes.add([*list(box), 0.0, height], FACADE, color, param)
                        if not back_row and rng.random() < 0.3:
                            sa = a + float(rng.uniform(0.5, max(0.6, width - 4.0)))
                            f = road.centre + side * setback
                            sbox = _to_xy(road.axis, sa, sa + float(rng.uniform(2.0, 3.5)), f - side * 0.12, f)
                            city.boxes.add(
                                [*list(sbox), 3.0, 3.8], SIGN, vehicle_color(rng), (float(rng.random()), 0, 0, 0)
                            )
                    a += width + gap
            b_lo, b_hi = road.busy if road.busy is not None else (road.lo, road.hi)
            # Parked vehicles in the parking strip.
            a = b_lo + float(rng.uniform(0, 8))
            while a < b_hi:
                step = float(rng.uniform(1.0, 6.0))
                if rng.random() < lay.parked_prob:
                    L = _vehicle(
                        city,
                        rng,
                        road.axis,
                        a + 3.0,
                        road.centre + side * (rh - PARKING_LANE_M / 2),
                        1.0,
                        lay.big_vehicle_prob,
                        ri,
                    )
                    step += max(L, 4.5)
                else:
                    step += 5.0
                a += step
            # Stopped vehicles in the driving lanes (the path corridor test removes those in the way).
            lane_c = road.centre + side * (rh - PARKING_LANE_M) / 2
            for _ in range(int(lay.oncoming_per_100m * (b_hi - b_lo) / 200.0 + rng.random())):
                _vehicle(city, rng, road.axis, float(rng.uniform(b_lo, b_hi)), lane_c, -side, lay.big_vehicle_prob, ri)
            # Street furniture on the sidewalk.
            a = b_lo + float(rng.uniform(0, lay.pole_spacing_m))
            while a < b_hi:
                _cyl(
                    city,
                    road.axis,
                    a,
                    road.centre + side * (rh + 0.45),
                    0.09,
                    float(rng.uniform(5.5, 9.0)),
                    POLE,
                    (0.35, 0.36, 0.38),
                )
                a += lay.pole_spacing_m * float(rng.uniform(0.7, 1.3))
            a = b_lo + float(rng.uniform(0, lay.tree_spacing_m))
            while a < b_hi:
                c = road.centre + side * (rh + sw * float(rng.uniform(0.55, 0.85)))
                trunk_h, r = float(rng.uniform(2.0, 3.5)), float(rng.uniform(1.2, 2.8))
                if _cyl(
                    city, road.axis, a, c, float(rng.uniform(0.12, 0.25)), trunk_h + r * 0.6, TRUNK, (0.35, 0.25, 0.17)
                ):
                    cx, cy = (a, c) if road.axis == 0 else (c, a)
                    green = np.array(look.grass_tint) * rng.uniform(0.7, 1.3) + rng.normal(0, 0.03, 3)
                    city.sphs.add([cx, cy, trunk_h + r * 0.85, r], FOLIAGE, green, (float(rng.random()), 0, 0, 0))
                a += lay.tree_spacing_m * float(rng.uniform(0.6, 1.5))
            n_clutter = int(lay.clutter_per_100m * (b_hi - b_lo) / 100.0)
            for _ in range(n_clutter):
                _clutter(city, rng, road, side, sw, lay.fence_prob, b_lo, b_hi)
    return Scene(
        params.seed,
        Style(
            params.family,
            rh_main,
            sw,
            lay.height_range_m,
            lay.setback_range_m,
            ((0.5, 0.5, 0.5),),
            lay.brick_prob,
            lay.tree_spacing_m,
            look.sky_horizon,
            look.sky_zenith,
            look.cloudiness,
            look.sun_dir,
            look.ambient,
            look.marking_color,
        ),
        city.boxes.build(),
        city.cyls.build(),
        city.sphs.build(),
        (float(path[:, 0].min()), float(path[:, 0].max())),
        look=look,
        roads=tuple(roads),
    )


def _cyl(
    city: _City, axis: int, along: float, across: float, r: float, h: float, mat: int, col: tuple[float, float, float]
) -> bool:
    """A vertical cylinder on the sidewalk at (along, across) of an ``axis`` road, if it is clear."""
    cx, cy = (along, across) if axis == 0 else (across, along)
    if not city.path_clear((cx - r, cx + r, cy - r, cy + r), 1.4) or not city.off_asphalt(
        (cx - r, cx + r, cy - r, cy + r), -1
    ):
        return False
    city.cyls.add([cx, cy, r, 0.15, h], mat, col)
    return True


def _clutter(
    city: _City, rng: np.random.Generator, road: Road, side: float, sw: float, fence_prob: float, lo: float, hi: float
) -> None:
    """One piece of street furniture between along ``lo`` and ``hi``: bin, bollard, sign, bench,
    fence, wall or hedge."""
    rh = road.half
    a = float(rng.uniform(lo, hi))
    kind = rng.random()
    if kind < fence_prob:  # fence / wall / hedge along the back of the sidewalk
        length = float(rng.uniform(5.0, 30.0))
        c0 = road.centre + side * (rh + sw + 0.05)
        sub = rng.random()
        if sub < 0.4:
            th, h, mat = 0.06, float(rng.uniform(0.9, 1.8)), FENCE
            col = vehicle_color(rng)
        elif sub < 0.7:
            th, h, mat = float(rng.uniform(0.2, 0.4)), float(rng.uniform(0.8, 2.5)), WALL
            col = facade_color(rng, city.look)
        else:
            th, h, mat = float(rng.uniform(0.7, 1.5)), float(rng.uniform(0.8, 1.9)), HEDGE
            k = float(rng.uniform(0.6, 1.3))
            col = (0.2 * k, 0.38 * k, 0.13 * k)
        box = _to_xy(road.axis, a, a + length, c0, c0 + side * th)
        if city.off_street(_to_xy(road.axis, a, a + length, c0 + side * 0.3, c0 + side * th)) and city.path_clear(
            box, 1.5
        ):
            city.boxes.add([*list(box), 0.0, h], mat, col, (float(rng.random()), float(rng.uniform(0.08, 0.25)), 0, 0))
        return
    c = road.centre + side * (rh + sw * float(rng.uniform(0.15, 0.9)))
    if kind < fence_prob + (1 - fence_prob) * 0.3:  # a sign on a post
        if _cyl(city, road.axis, a, c, 0.04, 2.9, POLE, (0.5, 0.5, 0.52)):
            w = float(rng.uniform(0.5, 0.9))
            box = _to_xy(road.axis, a - 0.02, a + 0.02, c - w / 2, c + w / 2)
            city.boxes.add(
                [*list(box), 2.1, 2.1 + float(rng.uniform(0.5, 0.9))],
                SIGN,
                vehicle_color(rng),
                (float(rng.random()), 0, 0, 0),
            )
        return
    s = float(rng.uniform(0.4, 1.2))
    h = float(rng.uniform(0.6, 1.3))
    box = _to_xy(road.axis, a, a + s, c, c + side * s * float(rng.uniform(0.5, 1.0)))
    if city.path_clear(box, 1.5) and city.off_asphalt(box, -1):
        city.boxes.add([*list(box), 0.15, 0.15 + h], WALL, vehicle_color(rng), (float(rng.random()), 0.1, 0, 0))


def build_randomized(drive: Any, cfg: Any, traj_duration_s: float) -> None:
    """Set up a :class:`~.drive.SyntheticDrive` for ``cfg.world`` in {randomized, heldout} or
    ``cfg.motion`` in {handheld, drone}: settings, route (or walk), city, intrinsics, camera mount
    (replacing the rig's ``p_bc_m`` and mount angles), renderer, camera model and degradation."""
    from dataclasses import replace

    from dynadepth_core.data.synthetic.degrade import Degrader
    from dynadepth_core.data.synthetic.handheld import HANDHELD_P_BC_M, PROFILES, HandheldTrajectory
    from dynadepth_core.data.synthetic.renderer import Renderer
    from dynadepth_core.data.synthetic.sensor import SensorModel
    from dynadepth_core.data.synthetic.world import ego_lane, generate_scene, style_for_seed

    profile = PROFILES.get(cfg.motion)  # a walk with a handheld camera or a drone's flight; None: the car
    drive.degrader = Degrader(cfg.degrade, cfg.seed, cfg.width, cfg.height)
    if cfg.world == "default":  # the four-style street, walked with a handheld camera (or flown along)
        if profile is None:  # SyntheticDrive builds the default world's car drive itself
            raise SynthError(f"--motion {cfg.motion!r} has no motion profile; use one of {', '.join(PROFILES)}")
        lane_y, _ = ego_lane(style_for_seed(cfg.seed, cfg.style_index))
        h_cam = float(np.random.default_rng([cfg.seed, 7006]).uniform(*profile.height_m))
        walk = RouteTrajectory(cfg.seed, traj_duration_s, lane_y, walk=True, with_turns=False, height_m=h_cam - 0.03)
        drive.trajectory = HandheldTrajectory(walk, cfg.seed, traj_duration_s, profile)
        drive.scene = generate_scene(
            cfg.seed,
            drive.trajectory.x_range(traj_duration_s),
            cfg.style_index,
            moving_cars=cfg.degrade == "moving-objects",
        )
        rig = replace(cfg.rig, p_bc_m=HANDHELD_P_BC_M)
        drive.cfg = replace(cfg, rig=rig)
        drive.K = rig.K(cfg.width, cfg.height)
        drive.T_bc = rig.T_bc()
        drive.renderer = Renderer(drive.scene, drive.K, cfg.width, cfg.height, cfg.supersample)
        return
    params = sample_world(cfg.seed, cfg.world)
    cam = params.camera
    if cfg.fx_over_w is not None:  # the user's focal length; every other draw of the world unchanged
        cam = replace(cam, fx_over_w=float(cfg.fx_over_w))
    lane_half = (params.layout.road_half_m - PARKING_LANE_M) / 2.0
    drive.world_params = params
    if profile is not None:
        offset, slope = profile.mount_height_map  # the world's 1.0-2.2 m mount height -> the camera's
        h_cam = offset + slope * (cam.height_m - 1.0)
        route = RouteTrajectory(cfg.seed, traj_duration_s, -lane_half, walk=True, height_m=h_cam - 0.03)
        p_bc = HANDHELD_P_BC_M
    else:
        route = RouteTrajectory(cfg.seed, traj_duration_s, lane_y=-lane_half)
        p = cfg.rig.p_bc_m
        p_bc = (p[0], p[1], cam.height_m - IMU_HEIGHT_M)
    drive.scene = generate_city(params, route)
    body: Any = route if profile is None else HandheldTrajectory(route, cfg.seed, traj_duration_s, profile)
    if cfg.side_slip:  # validate() allows it for the car only
        body = SideSlipTrajectory(body, cfg.seed)
    g, az = np.deg2rad(params.layout.grade_deg), params.layout.grade_azimuth_rad
    axis = np.array([-np.sin(az), np.cos(az), 0.0])  # rotating about it lifts the azimuth direction
    K_ax = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R_ws = np.eye(3) - np.sin(g) * K_ax + (1 - np.cos(g)) * K_ax @ K_ax  # rotation by -g about the axis
    drive.trajectory = GradedTrajectory(body, R_ws)
    rig = replace(cfg.rig, p_bc_m=p_bc, mount_rpy_deg=(cam.roll_deg, cam.pitch_deg, cam.yaw_deg))
    drive.cfg = replace(cfg, rig=rig)
    drive.K = cam.K(cfg.width, cfg.height)
    drive.T_bc = rig.T_bc()
    # Narrower culling strips than the default world's 32 px: the city has more primitives per wedge
    # (measured ~30 % faster at 320 px wide, the same at 640).
    strip = max(16, cfg.width // 20)
    drive.renderer = Renderer(drive.scene, drive.K, cfg.width, cfg.height, cfg.supersample, strip_px=strip)
    T_sw = np.eye(4)
    T_sw[:3, :3] = R_ws.T
    drive.renderer.T_sw = T_sw
    drive.sensor = SensorModel(params.image, cfg.seed, cfg.width, cfg.height)
