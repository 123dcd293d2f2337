"""KITTI OXTS RT3003 records (30 fields per line) and the devkit's pose from GNSS.

Fields (KITTI raw ``dataformat.txt``): lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au
wx wy wz wf wl wu pos_accuracy vel_accuracy navstat numsats posmode velmode orimode.
The IMU body frame is x forward, y left, z up (REP 103, ``imu_link``); ``ax, ay, az`` are the
specific force in that frame (about +9.81 on z at rest) and ``wx, wy, wz`` the body rates — the
signals DynaDepth uses. Position follows the devkit (``convertOxtsToPose.m``): a Mercator
projection with the scale of the first fix's latitude, relative to the first fix; the orientation
``R_odom_imu = Rz(yaw) Ry(pitch) Rx(roll)`` keeps the odom frame gravity-aligned (ENU).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

EARTH_RADIUS_M = 6378137.0
N_FIELDS = 30
FIELD_NAMES = (
    "lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu "
    "pos_accuracy vel_accuracy navstat numsats posmode velmode orimode"
).split()
_IDX = {name: i for i, name in enumerate(FIELD_NAMES)}


def parse_oxts_line(text: str) -> np.ndarray | None:
    """30 floats, or None for a truncated/garbled line (the caller counts the skip)."""
    parts = text.split()
    if len(parts) != N_FIELDS:
        return None
    try:
        values = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError:
        return None
    return values if np.isfinite(values[:23]).all() else None


def read_oxts_file(path: Path) -> np.ndarray | None:
    """One ``oxts/data/NNNNNNNNNN.txt`` file -> (30,), None if missing or malformed."""
    try:
        text = path.read_text()
    except OSError:
        return None
    lines = [line for line in text.splitlines() if line.strip()]
    return parse_oxts_line(lines[0]) if lines else None


def field(values: np.ndarray, name: str) -> np.ndarray:
    """Column ``name`` of an (N, 30) record array."""
    return values[..., _IDX[name]]


def rotation_from_rpy(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` for (N,) angles in rad -> (N, 3, 3)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack(
        (
            np.stack((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr), -1),
            np.stack((sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr), -1),
            np.stack((-sp, cp * sr, cp * cr), -1),
        ),
        -2,
    )


@dataclass(frozen=True)
class MercatorOrigin:
    """The devkit's Mercator scale (from the first fix's latitude) and the first fix's position."""

    scale: float
    origin_m: np.ndarray

    @staticmethod
    def from_first_fix(lat_deg: float, lon_deg: float, alt_m: float) -> MercatorOrigin:
        scale = math.cos(math.radians(lat_deg))
        return MercatorOrigin(scale, np.zeros(3) + _mercator(scale, lat_deg, lon_deg, alt_m))

    def position(self, lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
        """(N,) lat/lon/alt -> (N, 3) metres in the odom frame (x east, y north, z up)."""
        return _mercator(self.scale, lat_deg, lon_deg, alt_m) - self.origin_m


def _mercator(
    scale: float, lat_deg: np.ndarray | float, lon_deg: np.ndarray | float, alt_m: np.ndarray | float
) -> np.ndarray:
    mx = scale * np.asarray(lon_deg) * math.pi * EARTH_RADIUS_M / 180.0
    my = scale * EARTH_RADIUS_M * np.log(np.tan((90.0 + np.asarray(lat_deg)) * math.pi / 360.0))
    return np.stack(np.broadcast_arrays(mx, my, np.asarray(alt_m, dtype=np.float64)), -1)


def inverse_mercator(scale: float, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of the devkit projection: metres (with the same scale) -> lat, lon in degrees."""
    lon = x_m * 180.0 / (math.pi * EARTH_RADIUS_M * scale)
    lat = 360.0 / math.pi * np.arctan(np.exp(y_m / (scale * EARTH_RADIUS_M))) - 90.0
    return lat, lon
