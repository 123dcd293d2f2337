"""Distorted camera images -> pinhole images (OpenCV remap maps computed once per calibration).

The networks, the warping and the published depth assume a pinhole camera. A CameraInfo whose ``D``
is non-zero under one of the ROS distortion models

* ``plumb_bob`` (radial-tangential k1 k2 p1 p2 [k3]; EuRoC's ``radial-tangential``),
* ``rational_polynomial`` (k1 k2 p1 p2 k3 k4 k5 k6),
* ``equidistant`` (Kannala-Brandt fisheye k1 k2 k3 k4; TUM-VI, Kalibr ``equidistant``),

is undistorted first. **The pinhole image** has the size of the input image and the intrinsics

* ``P[:3, :3]`` of the CameraInfo when ``P`` is set (fx, fy > 0): the ROS convention, the image
  ``image_proc`` would produce (the rectifying rotation ``R`` is ignored: one camera, no stereo
  rectification);
* otherwise OpenCV's optimal new camera matrix with ``alpha = 0`` (``balance = 0`` for fisheye):
  every output pixel sees the scene, no black borders (what ``camera_calibration`` writes as ``P``).

An image of another size than the calibration (a downscaled stream) has its K and P scaled first
(pixel-centre convention); D is dimensionless and stays. Zero or empty D means "already pinhole":
the image passes through untouched with its K. Maps are cached per (calibration, image size), so a
stream pays for ``cv2.initUndistortRectifyMap`` once and then one ``cv2.remap`` per frame.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from dynadepth_core.errors import InputError

DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
_D_LENGTHS = {"plumb_bob": (4, 5, 8, 12, 14), "rational_polynomial": (8, 12, 14), "equidistant": (4,)}


class DistortionError(InputError):
    """A CameraInfo's distortion cannot be removed (unknown model, wrong number of coefficients)."""


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics of one camera as a CameraInfo carries them.

    K (3, 3) px; ``width``/``height`` the calibration's image size (0 = same as the image);
    ``distortion_model`` a ROS name; ``D`` its coefficients; ``P`` (3, 4) the projection of the
    rectified image, or None when unset (all zeros).
    """

    K: np.ndarray
    width: int = 0
    height: int = 0
    distortion_model: str = "plumb_bob"
    D: tuple[float, ...] = ()
    P: np.ndarray | None = field(default=None)

    @property
    def distorted(self) -> bool:
        """True when D has a non-zero coefficient (the image needs undistortion)."""
        return any(float(d) != 0.0 for d in self.D)

    def key(self) -> bytes:
        """Bytes identifying the calibration (for caching maps)."""
        p = b"" if self.P is None else np.asarray(self.P, np.float64).tobytes()
        return b"|".join([
            np.asarray(self.K, np.float64).tobytes(), np.asarray(self.D, np.float64).tobytes(), p,
            self.distortion_model.encode(), f"{self.width}x{self.height}".encode(),
        ])


def calibration_from_arrays(
    K: np.ndarray, width: int, height: int, distortion_model: str = "", D: Sequence[float] | np.ndarray = (),
    P: Sequence[float] | np.ndarray | None = None,
) -> CameraCalibration:
    """A :class:`CameraCalibration` from CameraInfo fields (``P`` flat (12,) or (3, 4); zeros = unset)."""
    p_arr = None
    if P is not None:
        p = np.asarray(P, dtype=np.float64).reshape(-1)
        if p.size == 12 and np.isfinite(p).all() and p[0] > 0 and p[5] > 0:
            p_arr = p.reshape(3, 4).copy()
    d = tuple(float(v) for v in np.asarray(D, dtype=np.float64).reshape(-1))
    return CameraCalibration(np.asarray(K, np.float64).reshape(3, 3).copy(), int(width), int(height),
                             str(distortion_model or "plumb_bob"), d, p_arr)


def scale_intrinsic_rows(M: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Scale the first two rows of K (3, 3) or P (3, 4) for a resized image (pixel-centre convention)."""
    out = np.asarray(M, dtype=np.float64).copy()
    out[0, :] *= sx
    out[1, :] *= sy
    # (u + 0.5) scales: the principal point shifts by half a pixel each way
    out[0, 2] += 0.5 * sx - 0.5
    out[1, 2] += 0.5 * sy - 0.5
    return out


def scaled_to_image(calib: CameraCalibration, image_wh: tuple[int, int]) -> CameraCalibration:
    """``calib`` with K and P scaled to an image of ``image_wh`` = (width, height)."""
    w, h = calib.width, calib.height
    if w <= 0 or h <= 0 or (w, h) == tuple(image_wh):
        return CameraCalibration(calib.K, int(image_wh[0]), int(image_wh[1]), calib.distortion_model, calib.D, calib.P)
    sx, sy = image_wh[0] / w, image_wh[1] / h
    P = None if calib.P is None else scale_intrinsic_rows(calib.P, sx, sy)
    return CameraCalibration(scale_intrinsic_rows(calib.K, sx, sy), int(image_wh[0]), int(image_wh[1]),
                             calib.distortion_model, calib.D, P)


def _check(calib: CameraCalibration) -> np.ndarray:
    model = calib.distortion_model
    if model not in DISTORTION_MODELS:
        raise DistortionError(
            f"camera distortion model {model!r} with non-zero D is not supported: use one of "
            f"{', '.join(DISTORTION_MODELS)}, or publish a rectified image with D = 0"
        )
    d = np.asarray(calib.D, dtype=np.float64)
    if d.size not in _D_LENGTHS[model] or not np.isfinite(d).all():
        raise DistortionError(
            f"{model} distortion needs {' or '.join(map(str, _D_LENGTHS[model]))} finite coefficients, got "
            f"{d.tolist()}: fix the camera calibration"
        )
    return d


def pinhole_K(calib: CameraCalibration) -> np.ndarray:
    """The K (3, 3) of the undistorted image of ``calib`` (already scaled to its image size)."""
    if not calib.distorted:
        return np.asarray(calib.K, np.float64).copy()
    if calib.P is not None:
        return calib.P[:3, :3].copy()
    d = _check(calib)
    size = (calib.width, calib.height)
    if calib.distortion_model == "equidistant":
        return np.asarray(cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
            calib.K, d.reshape(4, 1), size, np.eye(3), balance=0.0), np.float64)
    K_new, _ = cv2.getOptimalNewCameraMatrix(calib.K, d, size, 0.0, size)
    return np.asarray(K_new, np.float64)


@dataclass(frozen=True)
class UndistortMaps:
    """Remap tables of one calibration at one image size, and the pinhole K (3, 3) they produce."""

    map1: np.ndarray
    map2: np.ndarray
    K: np.ndarray
    width: int
    height: int


def build_maps(calib: CameraCalibration) -> UndistortMaps:
    """Compute the remap tables (fixed-point CV_16SC2) of a distorted ``calib`` at its own size."""
    d = _check(calib)
    K_new = pinhole_K(calib)
    size = (calib.width, calib.height)
    if calib.distortion_model == "equidistant":
        m1, m2 = cv2.fisheye.initUndistortRectifyMap(calib.K, d.reshape(4, 1), np.eye(3), K_new, size, cv2.CV_16SC2)
    else:
        m1, m2 = cv2.initUndistortRectifyMap(calib.K, d, np.eye(3), K_new, size, cv2.CV_16SC2)
    return UndistortMaps(m1, m2, K_new, calib.width, calib.height)


class Undistorter:
    """Undistort images of a few calibrations; maps built once each (LRU of ``max_cached``). Thread-safe."""

    def __init__(self, max_cached: int = 4) -> None:
        self._maps: collections.OrderedDict[bytes, UndistortMaps] = collections.OrderedDict()
        self._max = max_cached
        self._lock = threading.Lock()
        self.maps_built = 0

    def maps_for(self, calib: CameraCalibration, image_wh: tuple[int, int]) -> UndistortMaps | None:
        """The maps for an image of ``image_wh`` (width, height), or None when it needs no undistortion."""
        if not calib.distorted:
            return None
        scaled = scaled_to_image(calib, image_wh)
        key = scaled.key()
        with self._lock:
            maps = self._maps.get(key)
            if maps is not None:
                self._maps.move_to_end(key)
                return maps
        maps = build_maps(scaled)
        with self._lock:
            self._maps[key] = maps
            self.maps_built += 1
            while len(self._maps) > self._max:
                self._maps.popitem(last=False)
        return maps

    def __call__(self, image: np.ndarray, calib: CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
        """``image (H, W[, C])`` of ``calib`` -> (pinhole image of the same size and dtype, its K (3, 3)).

        A calibration without distortion returns the image itself and K scaled to its size.
        """
        h, w = image.shape[:2]
        maps = self.maps_for(calib, (w, h))
        if maps is None:
            return image, scaled_to_image(calib, (w, h)).K.copy()
        out = cv2.remap(image, maps.map1, maps.map2, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        return out, maps.K.copy()
