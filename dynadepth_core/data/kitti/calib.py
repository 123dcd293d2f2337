"""KITTI raw calibration: ``calib_cam_to_cam.txt``, ``calib_imu_to_velo.txt``, ``calib_velo_to_cam.txt``.

The extrinsic chain of each rectified camera ``i`` (Geiger et al., IJRR 2013, Sec. "Calibration"):
``T_camI_imu = T_camI_cam0rect @ R_rect_00 @ T_cam0_velo @ T_velo_imu``, where ``T_camI_cam0rect`` is
the pure translation ``P_rect_0I[:, 3] / f`` that ``P_rect_0I = K_I [I | t_I]`` encodes (x: baseline).
Every camera gets its own chain, computed once; the original DynaDepth code rotated the right
camera's translation a second time (DESIGN.md pitfall 2) — our test checks that
``T_cam3_imu @ inv(T_cam2_imu)`` is a pure translation of the stereo baseline.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dynadepth_core.data.kitti.errors import KittiError


def read_calib_file(path: Path) -> dict[str, np.ndarray]:
    """``key: v1 v2 ...`` lines -> {key: float64 array}; non-numeric values (calib_time) are skipped."""
    if not path.is_file():
        raise KittiError(f"missing calibration file {path}: pass --calib DATE (the folder with calib_*.txt)")
    out: dict[str, np.ndarray] = {}
    for line in path.read_text().splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        try:
            out[key.strip()] = np.array([float(x) for x in value.split()], dtype=np.float64)
        except ValueError:
            continue
    return out


def _need(data: dict[str, np.ndarray], key: str, size: int, path: Path) -> np.ndarray:
    if key not in data or data[key].size != size:
        raise KittiError(f"{path}: entry {key!r} with {size} numbers is missing or malformed")
    return data[key]


def _rt(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = r.reshape(3, 3)
    out[:3, 3] = t.reshape(3)
    return out


@dataclass(frozen=True)
class CameraCalib:
    """One rectified camera: ``K (3, 3)``, ``P_rect (3, 4)``, image size (w, h), ``T_cam_imu (4, 4)``."""

    name: str
    K: np.ndarray
    P_rect: np.ndarray
    width: int
    height: int
    T_cam_imu: np.ndarray


@dataclass(frozen=True)
class KittiCalib:
    """The calibration of one KITTI recording day."""

    T_velo_imu: np.ndarray
    T_cam0_velo: np.ndarray
    R_rect_00: np.ndarray
    cameras: dict[str, CameraCalib]

    def camera(self, name: str) -> CameraCalib:
        """The camera ``'02'`` etc.; a clear error for unknown ones."""
        if name not in self.cameras:
            raise KittiError(f"camera {name!r} not in the calibration (have {sorted(self.cameras)})")
        return self.cameras[name]


def load_calib(calib_dir: Path) -> KittiCalib:
    """Read the three calibration files of ``calib_dir`` (KITTI's ``DATE/`` folder)."""
    cam_path = calib_dir / "calib_cam_to_cam.txt"
    imu_path = calib_dir / "calib_imu_to_velo.txt"
    velo_path = calib_dir / "calib_velo_to_cam.txt"
    cam = read_calib_file(cam_path)
    imu = read_calib_file(imu_path)
    velo = read_calib_file(velo_path)
    t_velo_imu = _rt(_need(imu, "R", 9, imu_path), _need(imu, "T", 3, imu_path))
    t_cam0_velo = _rt(_need(velo, "R", 9, velo_path), _need(velo, "T", 3, velo_path))
    r_rect = np.eye(4)
    r_rect[:3, :3] = _need(cam, "R_rect_00", 9, cam_path).reshape(3, 3)
    cameras: dict[str, CameraCalib] = {}
    for name in ("00", "01", "02", "03"):
        if f"P_rect_{name}" not in cam:
            continue
        p_rect = _need(cam, f"P_rect_{name}", 12, cam_path).reshape(3, 4)
        k = p_rect[:, :3].copy()
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise KittiError(f"{cam_path}: P_rect_{name} has a non-positive focal length")
        # P = K [I | t]  =>  t = K^-1 P[:, 3] (upper-triangular K: exact for KITTI's P_rect).
        t_cam_rect0 = np.eye(4)
        t_cam_rect0[:3, 3] = np.linalg.solve(k, p_rect[:, 3])
        size = cam.get(f"S_rect_{name}")
        width, height = (int(size[0]), int(size[1])) if size is not None and size.size == 2 else (1242, 375)
        cameras[name] = CameraCalib(
            name=name,
            K=k,
            P_rect=p_rect,
            width=width,
            height=height,
            T_cam_imu=t_cam_rect0 @ r_rect @ t_cam0_velo @ t_velo_imu,
        )
    if not cameras:
        raise KittiError(f"{cam_path}: no P_rect_0x entries found")
    return KittiCalib(T_velo_imu=t_velo_imu, T_cam0_velo=t_cam0_velo, R_rect_00=r_rect, cameras=cameras)
