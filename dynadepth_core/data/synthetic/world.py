"""Procedural street scenes: axis-aligned boxes, vertical cylinders and spheres in the street frame.

The street frame is the world ``w`` (= ``odom``): x along the street, y left, z up, road at z = 0.
A scene holds flat tensors per primitive kind (float32, one row per primitive) plus a material id,
a base colour and four material parameters per row; :mod:`.renderer` ray-casts them and
:mod:`.shading` turns (material, surface coordinates) into colours.

Layout across the street (y): road |y| < road_half (lanes, markings); kerb + sidewalk boxes
(0.15 m high) from the road edge outwards; building facades at varied set-backs behind the
sidewalk with gaps (alleys) and a second, taller row further back; parked cars at the kerbs; lamp
poles and trees on the sidewalks. Moving cars (the ``moving-objects`` degradation) are boxes with
a constant x velocity. Everything is drawn from ``numpy.random.default_rng([seed, ...])``, so a
seed gives the same scene on every machine.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

# Material ids (see shading.py).
SKY, ROAD, SIDEWALK, KERB, FACADE, ROOF, CAR_BODY, CAR_GLASS, TYRE, POLE, TRUNK, FOLIAGE, SIGN = range(13)
# Materials of the randomized worlds only (docs/SYNTHETIC.md); the default world never uses them.
FENCE, WALL, HEDGE = 13, 14, 15


@dataclass(frozen=True)
class Style:
    """Per-scene look: building heights/colours, street width, vegetation, sky and sun."""

    name: str
    road_half_m: float
    sidewalk_m: float
    height_range_m: tuple[float, float]
    setback_range_m: tuple[float, float]
    facade_palette: tuple[tuple[float, float, float], ...]
    brick_prob: float
    tree_spacing_m: float
    sky_horizon: tuple[float, float, float]
    sky_zenith: tuple[float, float, float]
    cloudiness: float
    sun_dir: tuple[float, float, float]
    ambient: float
    marking_color: tuple[float, float, float] = (0.92, 0.92, 0.88)


STYLES: tuple[Style, ...] = (
    Style(
        "downtown",
        8.5,
        4.0,
        (12.0, 30.0),
        (0.0, 1.5),
        ((0.62, 0.60, 0.56), (0.55, 0.52, 0.50), (0.70, 0.66, 0.58), (0.45, 0.47, 0.52), (0.66, 0.55, 0.45)),
        0.35,
        45.0,
        (0.80, 0.85, 0.92),
        (0.35, 0.55, 0.85),
        0.3,
        (0.5, -0.6, 0.62),
        0.45,
    ),
    Style(
        "suburb",
        6.0,
        3.0,
        (5.0, 10.0),
        (2.0, 7.0),
        ((0.85, 0.80, 0.70), (0.78, 0.70, 0.60), (0.90, 0.88, 0.82), (0.70, 0.75, 0.70), (0.80, 0.62, 0.50)),
        0.45,
        14.0,
        (0.85, 0.88, 0.93),
        (0.40, 0.62, 0.90),
        0.45,
        (-0.4, 0.5, 0.75),
        0.5,
    ),
    Style(
        "old_town",
        5.6,
        2.5,
        (8.0, 16.0),
        (0.0, 0.8),
        ((0.75, 0.55, 0.40), (0.82, 0.72, 0.52), (0.68, 0.45, 0.35), (0.80, 0.78, 0.70), (0.60, 0.62, 0.55)),
        0.7,
        30.0,
        (0.92, 0.82, 0.70),
        (0.45, 0.55, 0.78),
        0.2,
        (0.7, 0.45, 0.45),
        0.42,
        (0.95, 0.85, 0.35),
    ),
    Style(
        "industrial",
        7.0,
        3.5,
        (6.0, 14.0),
        (1.0, 9.0),
        ((0.58, 0.58, 0.58), (0.50, 0.55, 0.58), (0.62, 0.58, 0.50), (0.45, 0.42, 0.40), (0.70, 0.70, 0.68)),
        0.25,
        60.0,
        (0.78, 0.80, 0.82),
        (0.55, 0.60, 0.68),
        0.8,
        (0.2, -0.3, 0.93),
        0.6,
    ),
)


@dataclass
class PrimitiveSet:
    """One kind of primitive: ``geom (N, G)`` float32, ``material (N,)`` int64, ``color (N, 3)``,
    ``param (N, 4)`` (material-specific), ``vel_x (N,)`` [m/s] (0 for static ones)."""

    geom: torch.Tensor
    material: torch.Tensor
    color: torch.Tensor
    param: torch.Tensor
    vel_x: torch.Tensor

    def __len__(self) -> int:
        return int(self.geom.shape[0])


class _Builder:
    """Accumulates primitives of one kind as Python lists, then packs them into a PrimitiveSet."""

    def __init__(self, width: int) -> None:
        self.width = width
        self.rows: list[list[float]] = []
        self.mat: list[int] = []
        self.col: list[tuple[float, float, float]] = []
        self.par: list[tuple[float, float, float, float]] = []
        self.vel: list[float] = []

    def add(
        self,
        geom: list[float],
        mat: int,
        color: tuple[float, float, float] | np.ndarray,
        param: tuple[float, float, float, float] = (0, 0, 0, 0),
        vel_x: float = 0.0,
    ) -> None:
        self.rows.append([float(g) for g in geom])
        self.mat.append(mat)
        c = np.asarray(color, dtype=np.float64).clip(0, 1)
        self.col.append((float(c[0]), float(c[1]), float(c[2])))
        self.par.append(tuple(float(p) for p in param))  # type: ignore[arg-type]
        self.vel.append(float(vel_x))

    def build(self) -> PrimitiveSet:
        n = len(self.rows)
        return PrimitiveSet(
            torch.tensor(self.rows, dtype=torch.float32).reshape(n, self.width),
            torch.tensor(self.mat, dtype=torch.int64),
            torch.tensor(self.col, dtype=torch.float32).reshape(n, 3),
            torch.tensor(self.par, dtype=torch.float32).reshape(n, 4),
            torch.tensor(self.vel, dtype=torch.float32),
        )


@dataclass
class Scene:
    """A generated street: boxes ``geom = [xmin, xmax, ymin, ymax, zmin, zmax]``, vertical cylinders
    ``[cx, cy, r, zmin, zmax]``, spheres ``[cx, cy, cz, r]``; the road is the plane z = 0."""

    seed: int
    style: Style
    boxes: PrimitiveSet
    cylinders: PrimitiveSet
    spheres: PrimitiveSet
    x_range: tuple[float, float]
    extra: dict[str, float] = field(default_factory=dict)
    look: Any = None  # randomize.Look of the randomized worlds (None: the default world's shading)
    roads: tuple[Any, ...] = ()  # city.Road rectangles of the randomized worlds (asphalt on the ground plane)


def _jitter(rng: np.random.Generator, c: tuple[float, float, float], s: float) -> np.ndarray:
    return np.asarray(c) * rng.uniform(1 - s, 1 + s) + rng.normal(0, s * 0.3, 3)


def _car(b: _Builder, rng: np.random.Generator, x: float, y: float, heading_sign: float, vel_x: float = 0.0) -> None:
    """A car as boxes (under-body, four wheels, painted body, glass cabin) centred at (x, y)."""
    length, width = rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9)
    color = rng.choice(
        np.array(
            [
                [0.7, 0.05, 0.05],
                [0.1, 0.2, 0.55],
                [0.85, 0.85, 0.85],
                [0.1, 0.1, 0.1],
                [0.45, 0.47, 0.5],
                [0.15, 0.35, 0.2],
                [0.8, 0.65, 0.2],
                [0.6, 0.6, 0.62],
            ]
        )
    )
    color = np.clip(color * rng.uniform(0.85, 1.15), 0, 1)
    hl, hw = length / 2, width / 2
    # Dark under-body, four wheels (boxes whose side faces show a tyre + rim disc), painted body.
    b.add([x - hl + 0.5, x + hl - 0.5, y - hw + 0.15, y + hw - 0.15, 0.12, 0.34], TYRE, (0.05, 0.05, 0.05), vel_x=vel_x)
    r_wheel = rng.uniform(0.3, 0.34)
    for wx in (x - hl + 0.8, x + hl - 0.8):
        for side in (-1.0, 1.0):
            y_out = y + side * (hw - 0.02)
            y_in = y + side * (hw - 0.26)
            b.add(
                [wx - r_wheel, wx + r_wheel, min(y_in, y_out), max(y_in, y_out), 0.0, 2 * r_wheel],
                TYRE,
                (0.05, 0.05, 0.05),
                (1.0, r_wheel, 0, 0),
                vel_x=vel_x,
            )
    b.add(
        [x - hl, x + hl, y - hw, y + hw, 0.34 + 0.5 * r_wheel, rng.uniform(0.9, 1.0)],
        CAR_BODY,
        color,
        (heading_sign, 0, 0, 0),
        vel_x=vel_x,
    )
    cab_back = x - hl * 0.55 + heading_sign * 0.15 * hl
    cab_len = length * rng.uniform(0.45, 0.6)
    b.add(
        [cab_back, cab_back + cab_len, y - hw + 0.1, y + hw - 0.1, 0.9, rng.uniform(1.38, 1.5)],
        CAR_GLASS,
        color,
        vel_x=vel_x,
    )


def _building_row(
    b: _Builder, rng: np.random.Generator, style: Style, side: float, x0: float, x1: float, front: float, back_row: bool
) -> None:
    """Buildings along one side (``side`` = +1 left, -1 right) between x0 and x1, facade at |y| >= front."""
    x = x0
    while x < x1:
        width = rng.uniform(8.0, 24.0) * (1.6 if back_row else 1.0)
        gap = rng.uniform(2.0, 7.0) if rng.random() < (0.2 if not back_row else 0.35) else 0.0
        lo_h, hi_h = style.height_range_m
        height = rng.uniform(lo_h, hi_h) * (1.4 if back_row else 1.0)
        setback = front + rng.uniform(*style.setback_range_m) + (rng.uniform(18, 30) if back_row else 0.0)
        depth = rng.uniform(8.0, 16.0)
        color = _jitter(rng, style.facade_palette[rng.integers(len(style.facade_palette))], 0.08)
        brick = 1.0 if rng.random() < style.brick_prob else 0.0
        floor_h = rng.uniform(2.9, 3.6)
        win_spacing = rng.uniform(2.2, 3.6)
        # param: floor height, window spacing, brick flag, variant seed in [0, 1)
        param = (floor_h, win_spacing, brick, float(rng.random()))
        y_in, y_out = side * setback, side * (setback + depth)
        b.add([x, x + width, min(y_in, y_out), max(y_in, y_out), 0.0, height], FACADE, color, param)
        if not back_row and rng.random() < 0.3:  # a shop sign on the facade
            sx = x + rng.uniform(0.5, max(0.6, width - 4.0))
            sign_col = rng.choice(np.array([[0.8, 0.1, 0.1], [0.1, 0.3, 0.7], [0.95, 0.8, 0.1], [0.1, 0.55, 0.3]]))
            yy = side * (setback - 0.12)
            b.add(
                [sx, sx + rng.uniform(2.0, 3.5), min(yy, side * setback), max(yy, side * setback), 3.0, 3.8],
                SIGN,
                sign_col,
                (float(rng.random()), 0, 0, 0),
            )
        x += width + gap


PARKING_LANE_M = 2.0
"""Width of the parking strip along each kerb [m]; the driving lanes are inside it."""


def style_for_seed(seed: int, style_index: int | None = None) -> Style:
    """The scene style of a seed (or the one at ``style_index`` in :data:`STYLES`)."""
    return STYLES[(seed if style_index is None else style_index) % len(STYLES)]


def ego_lane(style: Style) -> tuple[float, float]:
    """(lane centre y, largest lateral excursion) [m] of the ego car in the right driving lane."""
    half = (style.road_half_m - PARKING_LANE_M) / 2.0
    return -half, max(0.3, half - 1.2)


def generate_scene(
    seed: int, x_range: tuple[float, float], style_index: int | None = None, moving_cars: bool = False
) -> Scene:
    """Generate the street for a drive covering street x in ``x_range`` [m] (deterministic per seed).

    ``style_index`` picks one of :data:`STYLES` (default: by seed); ``moving_cars`` adds traffic
    (oncoming and same-direction cars with constant speed) for the moving-objects degradation.
    """
    rng = np.random.default_rng([seed, 4242])
    style = style_for_seed(seed, style_index)
    ego_lane_y = ego_lane(style)[0]
    x0, x1 = x_range[0] - 60.0, x_range[1] + 260.0
    boxes, cyls, sphs = _Builder(6), _Builder(5), _Builder(4)
    rh, sw = style.road_half_m, style.sidewalk_m
    for side in (1.0, -1.0):
        # Kerb + sidewalk + forecourt: one slab from the road edge to far beyond the facades.
        y_in, y_out = side * rh, side * (rh + 120.0)
        boxes.add(
            [x0 - 500.0, x1 + 2000.0, min(y_in, y_out), max(y_in, y_out), 0.0, 0.15],
            SIDEWALK,
            (0.62, 0.61, 0.58),
            (rh, sw, 0, 0),
        )
        front = rh + sw
        _building_row(boxes, rng, style, side, x0, x1, front, back_row=False)
        _building_row(boxes, rng, style, side, x0 - 30.0, x1 + 60.0, front, back_row=True)
        # Parked cars along the kerb.
        x = x0 + rng.uniform(0, 10)
        while x < x1:
            if rng.random() < 0.55:
                _car(boxes, rng, x, side * (rh - PARKING_LANE_M / 2), 1.0)
            x += rng.uniform(5.5, 14.0)
        # Lamp poles and trees on the sidewalk.
        x = x0 + rng.uniform(0, 20)
        while x < x1:
            cyls.add([x, side * (rh + 0.45), 0.09, 0.15, rng.uniform(6.5, 8.0)], POLE, (0.35, 0.36, 0.38))
            x += rng.uniform(22.0, 35.0)
        x = x0 + rng.uniform(0, style.tree_spacing_m)
        while x < x1:
            ty = side * (rh + sw * rng.uniform(0.55, 0.8))
            trunk_h = rng.uniform(2.2, 3.2)
            r = rng.uniform(1.4, 2.6)
            cyls.add([x, ty, rng.uniform(0.12, 0.22), 0.15, trunk_h + r * 0.6], TRUNK, (0.35, 0.25, 0.17))
            green = np.array([0.22, 0.40, 0.15]) * rng.uniform(0.7, 1.2) + rng.normal(0, 0.03, 3)
            sphs.add([x, ty, trunk_h + r * 0.85, r], FOLIAGE, green, (float(rng.random()), 0, 0, 0))
            x += style.tree_spacing_m * rng.uniform(0.6, 1.5)
    if moving_cars:
        trng = np.random.default_rng([seed, 999])
        span = x_range[1] - x_range[0]
        for _ in range(max(3, int(span / 25))):  # oncoming traffic in the left lane
            _car(
                boxes,
                trng,
                trng.uniform(x_range[0], x_range[1] + 400.0),
                -ego_lane_y,
                -1.0,
                vel_x=-trng.uniform(7.0, 13.0),
            )
        for _ in range(max(2, int(span / 60))):  # traffic ahead in the ego lane, faster than the ego car
            _car(
                boxes,
                trng,
                trng.uniform(x_range[0] + 20.0, x_range[1] + 100.0),
                ego_lane_y,
                1.0,
                vel_x=trng.uniform(15.5, 18.0),
            )
    return Scene(seed, style, boxes.build(), cyls.build(), sphs.build(), (x0, x1))
