"""The synthetic KITTI-like rig: intrinsics scaled to the image size, camera/IMU extrinsics, noise.

Loaded from ``config/rig_synthetic.yaml`` (every key commented there); unknown keys are rejected.
Frames: ``b`` = ``imu_link`` = ``base_link`` (x forward, y left, z up); ``c`` = the left camera's
optical frame (x right, y down, z forward); the right camera (KITTI ``image_03``) sits
``baseline_m`` along +x of ``c`` with the same orientation.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.data.synthetic.errors import SynthError
from dynadepth_core.data.synthetic.trajectory import euler_zyx_to_matrix
from dynadepth_core.files import read_yaml_mapping
from dynadepth_core.imu.types import ImuNoise

# KITTI raw 2011_09_26 P_rect_02 at 1242 x 375: fx = fy = 721.5377, cx = 609.5593, cy = 172.854.
KITTI_SIZE = (375, 1242)
KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY = 721.5377, 721.5377, 609.5593, 172.854

# Optical axes (x right, y down, z forward) expressed in FLU body axes: columns of R_b_optical.
R_FLU_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

DEFAULT_RIG_PATH = Path(__file__).resolve().parents[3] / "config" / "rig_synthetic.yaml"


@dataclass(frozen=True)
class SyntheticRig:
    """Camera + IMU rig of the synthetic vehicle (SI units, angles in degrees in the YAML).

    p_bc_m: camera centre in the IMU frame [m]; mount_rpy_deg: extra roll/pitch/yaw of the camera
    relative to an ideal forward-looking mount [deg] (so the IMU is rotated from the camera by more
    than the optical-axis permutation); baseline_m: right camera offset along the left camera's x.
    """

    p_bc_m: tuple[float, float, float] = (1.08, -0.06, 0.72)
    mount_rpy_deg: tuple[float, float, float] = (0.6, 1.2, -0.8)
    baseline_m: float = 0.54
    imu_noise: ImuNoise = field(default_factory=ImuNoise)
    gnss_speed_std_mps: float = 0.05

    def K(self, width: int, height: int) -> np.ndarray:
        """KITTI-like pinhole intrinsics (3, 3) scaled from 1242 x 375 to ``width`` x ``height``."""
        sx, sy = width / KITTI_SIZE[1], height / KITTI_SIZE[0]
        # Scale the pixel-edge coordinates: a pixel centre x maps to (x + 0.5) * s - 0.5.
        return np.array(
            [
                [KITTI_FX * sx, 0.0, (KITTI_CX + 0.5) * sx - 0.5],
                [0.0, KITTI_FY * sy, (KITTI_CY + 0.5) * sy - 0.5],
                [0.0, 0.0, 1.0],
            ]
        )

    def R_bc(self) -> np.ndarray:
        """Rotation (3, 3) camera optical -> IMU body."""
        r, p, y = np.deg2rad(np.asarray(self.mount_rpy_deg, dtype=np.float64))
        R_mount = euler_zyx_to_matrix(np.array([y]), np.array([p]), np.array([r]))[0]
        return R_mount @ R_FLU_OPTICAL

    def T_bc(self) -> np.ndarray:
        """``T_bc (4, 4)``: camera optical points -> IMU body frame."""
        T_bc = np.eye(4)
        T_bc[:3, :3] = self.R_bc()
        T_bc[:3, 3] = self.p_bc_m
        return T_bc

    def T_cb(self) -> np.ndarray:
        """``T_cb (4, 4)``: IMU body points -> camera optical frame."""
        return np.linalg.inv(self.T_bc())

    def T_b_cright(self) -> np.ndarray:
        """``T_b_c3 (4, 4)``: right camera (KITTI image_03) points -> IMU body frame."""
        T_c_c3 = np.eye(4)
        T_c_c3[0, 3] = self.baseline_m
        return self.T_bc() @ T_c_c3


def load_rig(path: str | Path | None = None) -> SyntheticRig:
    """Read a rig YAML (default ``config/rig_synthetic.yaml``); missing keys keep their defaults."""
    p = Path(path) if path is not None else DEFAULT_RIG_PATH
    if not p.exists():
        if path is None:
            return SyntheticRig()
        raise SynthError(f"rig file {p} does not exist: pass an existing YAML (see config/rig_synthetic.yaml)")
    data = read_yaml_mapping(p, "rig file", SynthError, "of keys")
    known = {f.name for f in fields(SyntheticRig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise SynthError(f"rig file {p}: unknown key(s) {unknown}; allowed keys are {sorted(known)}")
    kw: dict[str, Any] = {}
    for key in ("p_bc_m", "mount_rpy_deg"):
        if key in data:
            v = data[key]
            if not (isinstance(v, list) and len(v) == 3):
                raise SynthError(f"rig file {p}: {key} must be a list of 3 numbers, got {v!r}")
            kw[key] = tuple(float(x) for x in v)
    for key in ("baseline_m", "gnss_speed_std_mps"):
        if key in data:
            kw[key] = float(data[key])
    if "imu_noise" in data:
        nd = data["imu_noise"] or {}
        nk = {f.name for f in fields(ImuNoise)}
        bad = sorted(set(nd) - nk)
        if bad:
            raise SynthError(f"rig file {p}: unknown imu_noise key(s) {bad}; allowed are {sorted(nk)}")
        kw["imu_noise"] = ImuNoise(**{k: float(v) for k, v in nd.items()})
    return SyntheticRig(**kw)
