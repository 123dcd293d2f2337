"""Readers of the ASL dataset format (EuRoC MAV, TUM-VI): ``sensor.yaml`` and ``data.csv`` per sensor.

Layout (``mav0`` = the folder ``dynadepth euroc2bag --asl`` points at, or its parent)::

    mav0/cam0/sensor.yaml   T_BS (sensor -> body), resolution [W, H], intrinsics [fu, fv, cu, cv],
                            distortion_model radial-tangential | equidistant, distortion_coefficients
    mav0/cam0/data.csv      #timestamp [ns],filename
    mav0/cam0/data/<ns>.png
    mav0/imu0/sensor.yaml   T_BS, rate_hz, gyroscope/accelerometer noise densities and random walks
    mav0/imu0/data.csv      t [ns], w_RS_S x y z [rad/s], a_RS_S x y z [m/s^2]
    mav0/state_groundtruth_estimate0/data.csv
                            t [ns], p_RS_R x y z [m], q_RS w x y z, v_RS_R x y z [m/s], b_w (3), b_a (3)

``T_BS`` maps sensor-frame points into the body frame B (``x_B = T_BS x_S``): it is our
``T_base_<sensor>``. The ASL camera frame S is already the optical frame (x right, y down, z forward).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from dynadepth_core.data.euroc.errors import EurocError

# ASL distortion model name -> ROS CameraInfo distortion_model
ROS_DISTORTION = {"radial-tangential": "plumb_bob", "radtan": "plumb_bob", "equidistant": "equidistant"}


def find_mav0(path: Path) -> Path:
    """The folder holding ``cam0/`` and ``imu0/``: ``path`` itself or ``path/mav0``."""
    for cand in (path, path / "mav0"):
        if (cand / "cam0").is_dir() and (cand / "imu0").is_dir():
            return cand
    if not path.exists():
        raise EurocError(f"ASL folder {path} not found: pass the EuRoC sequence's mav0 folder (or its parent)")
    raise EurocError(f"{path} has no cam0/ and imu0/ (nor mav0/ with them): pass an ASL (EuRoC/TUM-VI) mav0 folder")


def read_sensor_yaml(path: Path) -> dict:
    """A sensor.yaml as a dict (OpenCV ``%YAML:1.0`` headers tolerated)."""
    if not path.is_file():
        raise EurocError(f"{path} not found: every ASL sensor folder has a sensor.yaml")
    text = "\n".join(line for line in path.read_text(errors="replace").splitlines() if not line.startswith("%"))
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise EurocError(f"{path}: invalid YAML ({str(err).splitlines()[0]}): is the file damaged?") from err
    if not isinstance(data, dict):
        raise EurocError(f"{path}: expected a YAML mapping, got {type(data).__name__}")
    return data


def T_BS(data: dict, source: Path) -> np.ndarray:
    """The sensor's ``T_BS (4, 4)`` (sensor -> body) from a parsed sensor.yaml."""
    node = data.get("T_BS")
    values = node.get("data") if isinstance(node, dict) else node
    try:
        T = np.asarray(values, dtype=np.float64).reshape(4, 4)
    except (TypeError, ValueError) as err:
        raise EurocError(f"{source}: T_BS must be 16 numbers (rows: 4, cols: 4, data: [...]), got {values!r}") from err
    R = T[:3, :3]
    rigid = np.allclose(T[3], [0, 0, 0, 1]) and np.allclose(R @ R.T, np.eye(3), atol=1e-4)
    if not np.isfinite(T).all() or not rigid:
        raise EurocError(f"{source}: T_BS is not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
    # re-orthonormalise the printed rotation (9-11 digits) so quaternions round-trip exactly
    u, _, vt = np.linalg.svd(R)
    T[:3, :3] = u @ vt
    return T


@dataclass(frozen=True)
class AslCamera:
    """One camera's calibration: ``K (3, 3)``, size, ROS distortion model and ``D``, ``T_base_cam (4, 4)``."""

    name: str
    K: np.ndarray
    width: int
    height: int
    distortion_model: str
    D: np.ndarray
    T_base_cam: np.ndarray
    rate_hz: float


def read_camera(folder: Path) -> AslCamera:
    """Parse ``camN/sensor.yaml`` (pinhole intrinsics, radtan/equidistant distortion)."""
    src = folder / "sensor.yaml"
    data = read_sensor_yaml(src)
    model = str(data.get("camera_model", "pinhole"))
    if model != "pinhole":
        raise EurocError(f"{src}: camera_model {model!r} is not supported: only pinhole (with distortion) is")
    try:
        fu, fv, cu, cv = (float(v) for v in data["intrinsics"])
        width, height = (int(v) for v in data["resolution"])
        coeffs = np.asarray(data.get("distortion_coefficients") or [], dtype=np.float64).reshape(-1)
    except (KeyError, TypeError, ValueError) as err:
        raise EurocError(
            f"{src}: needs intrinsics [fu, fv, cu, cv] and resolution [W, H] ({type(err).__name__}: {err})"
        ) from err
    asl_model = str(data.get("distortion_model", "radial-tangential"))
    if asl_model not in ROS_DISTORTION:
        raise EurocError(f"{src}: distortion_model {asl_model!r} unsupported: use {', '.join(ROS_DISTORTION)}")
    ros_model = ROS_DISTORTION[asl_model]
    if ros_model == "plumb_bob":  # ASL radtan k1 k2 p1 p2 -> ROS plumb_bob k1 k2 p1 p2 k3
        if coeffs.size not in (4, 5):
            raise EurocError(f"{src}: radial-tangential needs 4 (or 5) distortion coefficients, got {coeffs.size}")
        coeffs = np.concatenate([coeffs, np.zeros(5 - coeffs.size)])
    elif coeffs.size != 4:
        raise EurocError(f"{src}: equidistant needs 4 distortion coefficients, got {coeffs.size}")
    if not (fu > 0 and fv > 0 and width > 0 and height > 0 and np.isfinite([fu, fv, cu, cv]).all()):
        raise EurocError(f"{src}: intrinsics {[fu, fv, cu, cv]} / resolution {[width, height]} are not valid")
    K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
    return AslCamera(folder.name, K, width, height, ros_model, coeffs, T_BS(data, src),
                     float(data.get("rate_hz", 0) or 0))


@dataclass(frozen=True)
class AslImu:
    """The IMU's ``T_base_imu (4, 4)``, nominal rate and continuous noise densities (None when absent)."""

    T_base_imu: np.ndarray
    rate_hz: float
    gyro_noise: float | None
    accel_noise: float | None


def read_imu(folder: Path) -> AslImu:
    """Parse ``imu0/sensor.yaml``."""
    src = folder / "sensor.yaml"
    data = read_sensor_yaml(src)

    def num(key: str) -> float | None:
        v = data.get(key)
        return float(v) if isinstance(v, (int, float)) and np.isfinite(v) and v > 0 else None

    return AslImu(T_BS(data, src), float(data.get("rate_hz", 0) or 0), num("gyroscope_noise_density"),
                  num("accelerometer_noise_density"))


def csv_rows(path: Path, columns: int) -> Iterator[tuple[int, list[str] | None]]:
    """``(line number, fields)`` of a data.csv, comments skipped; fields None for a malformed row.

    A row is malformed when it has fewer than ``columns`` fields or its first field (the stamp, ns)
    is not an integer.
    """
    if not path.is_file():
        raise EurocError(f"{path} not found: every ASL sensor folder has a data.csv")
    with path.open(errors="replace") as handle:
        for lineno, line in enumerate(handle, 1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            fields = [f.strip() for f in text.split(",")]
            if len(fields) < columns or not fields[0].isdigit():
                yield lineno, None
            else:
                yield lineno, fields
