"""Domain randomization of the synthetic world: the ``randomized`` and ``heldout`` families.

``dynadepth synth --world {default,randomized,heldout}``. ``default`` is the original four-style
straight street (:mod:`.world`, bit-for-bit unchanged). The two other families draw every setting
below per seed from ``numpy.random.default_rng([seed, 2718, family id])`` (deterministic per seed),
build a street network around a route with real 90-degree turns (:mod:`.city`) and pass the
rendered image through a camera model (:mod:`.sensor`). The ranges (also in docs/SYNTHETIC.md):

camera (the training input is resized to the model size, so the field of view is what varies):
    fx / W              randomized [0.55, 0.64] U [0.70, 1.00]  (KITTI 0.58, EuRoC 0.61, phones 0.7-1.0)
                        heldout    [0.645, 0.695]                (a band never drawn by ``randomized``)
    fy = fx (square pixels); cx - (W-1)/2 in [-0.03, 0.03] W, cy - (H-1)/2 in [-0.06, 0.04] H
    camera height 1.0-2.2 m above the road, mount pitch +-5 deg, roll +-3 deg, yaw +-1.5 deg
layout:
    road half width 4.5-9.0 m, sidewalk 1.5-5.0 m, street plane graded 0-4 deg (up to 7 %) in any
    direction (slopes along some roads, cross slopes along the others; no crests), building heights
    4-30 m (``heldout``: 30-45 m towers), set-backs 0-8 m, gap (alley) probability 0.1-0.5, clutter
    and vehicle densities in :class:`Layout`
appearance:
    facade hue anywhere outside [0.40, 0.60] (``heldout``: inside [0.42, 0.58], saturated 0.3-0.5)
    sky: clear blue to overcast grey (``heldout``: dusk, warm orange horizon, violet zenith)
    sun elevation 15-70 deg, any azimuth, strength 0.35-0.75 (``heldout``: 6-12 deg, low sun);
    overcast in 25 % of ``randomized`` drives (no cast shadows, ambient 0.75-0.95)
image:
    exposure: metering 0.95 / (ambient + 0.5 sun strength) times 0.7-1.35, white balance gains
    0.85-1.15 per channel (red, blue), shot+read noise sigma 0-0.02,
    Gaussian blur sigma 0-0.8 px, vignetting 0-0.25, JPEG quality 35-95 (60 % of drives)

:func:`heldout_settings` names the held-out settings a parameter set uses; for every ``randomized``
draw it is empty (the ranges are disjoint by construction; tests/core/data/synthetic checks it).
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from dynadepth_core.data.synthetic.errors import SynthError

WORLDS = ("default", "randomized", "heldout")
MOTIONS = ("vehicle", "handheld", "drone")
_FAMILY_ID = {"randomized": 1, "heldout": 2}

FX_OVER_W_RANDOMIZED = ((0.55, 0.64), (0.70, 1.00))
FX_OVER_W_HELDOUT = (0.645, 0.695)
FACADE_HUE_HELDOUT = (0.40, 0.60)  # randomized facade hues lie outside this band
TOWER_HEIGHT_M = 30.0  # randomized buildings are below it; heldout ones above
SUN_ELEV_RANDOMIZED_DEG = (15.0, 70.0)
SUN_ELEV_HELDOUT_DEG = (6.0, 12.0)
DUSK_MIN_RB = 1.2  # heldout sky horizon red/blue ratio >= this; randomized <= 1.0


@dataclass(frozen=True)
class CameraParams:
    """Intrinsics as fractions of the image size and the camera mount above the road."""

    fx_over_w: float
    cx_off: float  # principal point offset from the image centre, fraction of W
    cy_off: float  # fraction of H
    height_m: float  # optical centre above the road at rest [m]
    roll_deg: float
    pitch_deg: float  # positive = camera looks down
    yaw_deg: float

    def K(self, width: int, height: int) -> np.ndarray:
        """Pinhole intrinsics (3, 3) for an image of ``width`` x ``height`` pixels."""
        f = self.fx_over_w * width
        cx = (width - 1) / 2.0 + self.cx_off * width
        cy = (height - 1) / 2.0 + self.cy_off * height
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Look:
    """Lighting, sky and material ranges of one scene (view-independent shading)."""

    sky_horizon: tuple[float, float, float]
    sky_zenith: tuple[float, float, float]
    cloud_color: tuple[float, float, float]
    cloudiness: float
    sun_dir: tuple[float, float, float]  # unit vector towards the sun, z up
    sun_color: tuple[float, float, float]
    sun_strength: float
    ambient: float
    shadows: bool
    haze_m: float
    facade_hues: tuple[tuple[float, float], ...]  # allowed hue intervals
    facade_sat: tuple[float, float]
    facade_val: tuple[float, float]
    road_albedo: float
    road_tint: tuple[float, float, float]
    paving_albedo: float
    grass_tint: tuple[float, float, float]
    texture_gain: float  # multiplies the procedural texture amplitudes
    marking_color: tuple[float, float, float]


@dataclass(frozen=True)
class Layout:
    """Street network and object densities."""

    road_half_m: float
    sidewalk_m: float
    height_range_m: tuple[float, float]
    setback_range_m: tuple[float, float]
    gap_prob: float
    brick_prob: float
    tree_spacing_m: float
    pole_spacing_m: float
    clutter_per_100m: float
    fence_prob: float
    parked_prob: float
    oncoming_per_100m: float
    big_vehicle_prob: float
    grade_deg: float  # tilt of the whole street plane against gravity (slopes / cross slopes)
    grade_azimuth_rad: float  # street-frame direction of steepest ascent


@dataclass(frozen=True)
class ImageParams:
    """The camera model applied to the rendered radiance (see :mod:`.sensor`)."""

    exposure: float
    wb_gains: tuple[float, float, float]
    noise_shot: float  # variance per unit intensity
    noise_read: float  # std
    blur_sigma_px: float  # at 640 px width (scaled with the image width)
    vignetting: float  # relative darkening at the image corner
    jpeg_quality: int  # 0 = no compression


@dataclass(frozen=True)
class WorldParams:
    """Everything drawn for one seed of a family."""

    family: str
    seed: int
    camera: CameraParams
    look: Look
    layout: Layout
    image: ImageParams


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _union_uniform(rng: np.random.Generator, intervals: tuple[tuple[float, float], ...]) -> float:
    """Uniform draw from a union of disjoint intervals (weighted by length)."""
    lens = np.array([b - a for a, b in intervals])
    k = int(rng.choice(len(intervals), p=lens / lens.sum()))
    return _u(rng, *intervals[k])


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, s, v)
    return (float(r), float(g), float(b))


def sample_world(seed: int, family: str) -> WorldParams:
    """The settings of ``seed`` in ``family`` (``randomized`` or ``heldout``)."""
    if family not in _FAMILY_ID:
        raise SynthError(f"--world {family!r}: sample_world takes 'randomized' or 'heldout' (default has no draws)")
    held = family == "heldout"
    rng = np.random.default_rng([seed, 2718, _FAMILY_ID[family]])
    fx = _u(rng, *FX_OVER_W_HELDOUT) if held else _union_uniform(rng, FX_OVER_W_RANDOMIZED)
    camera = CameraParams(
        fx_over_w=fx,
        cx_off=_u(rng, -0.03, 0.03),
        cy_off=_u(rng, -0.06, 0.04),
        height_m=_u(rng, 1.0, 2.2),
        roll_deg=_u(rng, -3.0, 3.0),
        pitch_deg=_u(rng, -5.0, 5.0),
        yaw_deg=_u(rng, -1.5, 1.5),
    )
    # Sky and sun.
    overcast = (not held) and rng.random() < 0.25
    az = _u(rng, 0.0, 2 * np.pi)
    elev = np.deg2rad(_u(rng, *(SUN_ELEV_HELDOUT_DEG if held else SUN_ELEV_RANDOMIZED_DEG)))
    sun_dir = (float(np.cos(elev) * np.cos(az)), float(np.cos(elev) * np.sin(az)), float(np.sin(elev)))
    if held:  # dusk: warm horizon, violet zenith, warm sun
        horizon = _hsv(_u(rng, 0.04, 0.10), _u(rng, 0.35, 0.6), _u(rng, 0.85, 1.0))
        zenith = _hsv(_u(rng, 0.70, 0.80), _u(rng, 0.3, 0.5), _u(rng, 0.45, 0.7))
        cloud = _hsv(_u(rng, 0.02, 0.08), _u(rng, 0.2, 0.4), _u(rng, 0.8, 0.95))
        sun_color = _hsv(_u(rng, 0.06, 0.10), _u(rng, 0.25, 0.45), 1.0)
        cloudiness, strength, ambient, shadows = _u(rng, 0.1, 0.6), _u(rng, 0.45, 0.7), _u(rng, 0.35, 0.5), True
    elif overcast:
        g = _u(rng, 0.62, 0.88)
        horizon = _hsv(_u(rng, 0.55, 0.65), _u(rng, 0.0, 0.08), g)
        zenith = _hsv(_u(rng, 0.55, 0.65), _u(rng, 0.02, 0.12), g * _u(rng, 0.8, 1.0))
        cloud = _hsv(0.6, _u(rng, 0.0, 0.05), min(1.0, g * _u(rng, 1.0, 1.1)))
        sun_color = (1.0, 1.0, 1.0)
        cloudiness, strength, ambient, shadows = _u(rng, 0.8, 1.0), _u(rng, 0.05, 0.2), _u(rng, 0.75, 0.95), False
    else:  # clear to partly cloudy, blue sky (red/blue <= 1 by the hue range)
        horizon = _hsv(_u(rng, 0.52, 0.62), _u(rng, 0.05, 0.25), _u(rng, 0.8, 0.97))
        zenith = _hsv(_u(rng, 0.56, 0.64), _u(rng, 0.35, 0.7), _u(rng, 0.6, 0.9))
        cloud = _hsv(0.6, _u(rng, 0.0, 0.05), _u(rng, 0.88, 1.0))
        low = float(np.clip((np.rad2deg(elev) - 15.0) / 30.0, 0.0, 1.0))  # warmer, weaker sun when low
        sun_color = _hsv(0.1, 0.3 * (1.0 - low), 1.0)
        cloudiness, strength, ambient = _u(rng, 0.0, 0.7), _u(rng, 0.35, 0.75), _u(rng, 0.3, 0.55)
        shadows = True
    if held:
        hues: tuple[tuple[float, float], ...] = ((FACADE_HUE_HELDOUT[0] + 0.02, FACADE_HUE_HELDOUT[1] - 0.02),)
        sat = (0.3, 0.5)
    else:
        hues = ((0.0, FACADE_HUE_HELDOUT[0]), (FACADE_HUE_HELDOUT[1], 1.0))
        sat = (0.0, 0.45)
    look = Look(
        sky_horizon=horizon,
        sky_zenith=zenith,
        cloud_color=cloud,
        cloudiness=cloudiness,
        sun_dir=sun_dir,
        sun_color=sun_color,
        sun_strength=strength,
        ambient=ambient,
        shadows=shadows,
        haze_m=_u(rng, 300.0, 1500.0),
        facade_hues=hues,
        facade_sat=sat,
        facade_val=(0.35, 0.9),
        road_albedo=_u(rng, 0.15, 0.42),
        road_tint=(_u(rng, 0.95, 1.05), 1.0, _u(rng, 0.95, 1.06)),
        paving_albedo=_u(rng, 0.4, 0.7),
        grass_tint=_hsv(_u(rng, 0.17, 0.32), _u(rng, 0.35, 0.65), _u(rng, 0.3, 0.5)),
        texture_gain=_u(rng, 0.6, 1.6),
        marking_color=(0.92, 0.92, 0.88) if rng.random() < 0.75 else (0.95, 0.82, 0.3),
    )
    hmin = _u(rng, 4.0, 10.0)
    heights = (_u(rng, TOWER_HEIGHT_M, 35.0), _u(rng, 38.0, 45.0)) if held else (hmin, _u(rng, hmin + 3.0, 30.0))
    sb = _u(rng, 0.0, 4.0)
    layout = Layout(
        road_half_m=_u(rng, 4.5, 9.0),
        sidewalk_m=_u(rng, 1.5, 5.0),
        height_range_m=heights,
        setback_range_m=(sb, sb + _u(rng, 0.5, 4.0)),
        gap_prob=_u(rng, 0.1, 0.5),
        brick_prob=_u(rng, 0.0, 0.7),
        tree_spacing_m=_u(rng, 10.0, 60.0),
        pole_spacing_m=_u(rng, 15.0, 40.0),
        clutter_per_100m=_u(rng, 2.0, 12.0),
        fence_prob=_u(rng, 0.1, 0.6),
        parked_prob=_u(rng, 0.2, 0.8),
        oncoming_per_100m=_u(rng, 0.5, 4.0),
        big_vehicle_prob=_u(rng, 0.1, 0.4),
        grade_deg=_u(rng, 0.0, 4.0),
        grade_azimuth_rad=_u(rng, 0.0, 2 * np.pi),
    )
    auto_exposure = 0.95 / (look.ambient + 0.5 * look.sun_strength)  # a camera's metering, roughly
    image = ImageParams(
        exposure=auto_exposure * _u(rng, 0.7, 1.35),
        wb_gains=(_u(rng, 0.85, 1.15), 1.0, _u(rng, 0.85, 1.15)),
        noise_shot=_u(rng, 0.0, 2e-4),
        noise_read=_u(rng, 0.0, 0.012),
        blur_sigma_px=_u(rng, 0.0, 0.8),
        vignetting=_u(rng, 0.0, 0.25),
        jpeg_quality=int(rng.integers(35, 96)) if rng.random() < 0.6 else 0,
    )
    return WorldParams(family, seed, camera, look, layout, image)


def heldout_settings(p: WorldParams) -> list[str]:
    """Names of the held-out settings that ``p`` uses (empty for every ``randomized`` draw)."""
    used = []
    lo, hi = FX_OVER_W_HELDOUT
    if lo <= p.camera.fx_over_w <= hi:
        used.append("intrinsics fx/W in [0.645, 0.695]")
    h_lo, h_hi = FACADE_HUE_HELDOUT
    if any(h_lo < a and b < h_hi for a, b in p.look.facade_hues):
        used.append("facade hues in (0.40, 0.60)")
    if p.layout.height_range_m[1] > TOWER_HEIGHT_M:
        used.append("towers above 30 m")
    elev = float(np.rad2deg(np.arcsin(p.look.sun_dir[2])))
    if elev < SUN_ELEV_RANDOMIZED_DEG[0] and p.look.sun_strength > 0.3:
        used.append("low sun below 15 deg")
    r, _, b = p.look.sky_horizon
    if r >= DUSK_MIN_RB * max(b, 1e-6):
        used.append("dusk sky")
    return used


def facade_color(rng: np.random.Generator, look: Look) -> tuple[float, float, float]:
    """A facade base colour from the look's hue intervals and saturation/value ranges."""
    h = _union_uniform(rng, look.facade_hues)
    return _hsv(h, _u(rng, *look.facade_sat), _u(rng, *look.facade_val))


def vehicle_color(rng: np.random.Generator) -> tuple[float, float, float]:
    """A vehicle paint colour: any hue; greys, blacks and whites are common."""
    if rng.random() < 0.5:
        v = _u(rng, 0.05, 0.92)
        return (v, v, v * _u(rng, 0.97, 1.04))
    return _hsv(_u(rng, 0.0, 1.0), _u(rng, 0.3, 0.9), _u(rng, 0.15, 0.85))
