"""A tiny analytic camera+IMU drive written as a bag in the project schema (tests, benchmarks).

Not the synthetic world (``dynadepth synth``): the images are seeded noise patterns, but the
kinematics are exact, so the IMU, odometry and tf agree to rounding. The vehicle drives a circle
at constant speed ``speed_m_s`` and yaw rate ``yaw_rate_rad_s`` on flat ground (``odom`` z up); the
IMU sits offset and rotated from ``base_link`` and reads noise-free angular rate and specific force
``a_m = R_bw (a_w + g_w)`` (conventions.py). An optional gap removes the IMU samples of
``[gap_start_s, gap_start_s + gap_s)`` to exercise the dataset's rejection of IMU gaps.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.data.bag_writer import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    IMU,
    ODOMETRY,
    TF_MESSAGE,
    TWIST_COV,
    BagWriter,
    camera_info_msg,
    compressed_image_msg,
    depth_msg,
    gnss_velocity_msg,
    image_msg,
    imu_msg,
    odometry_msg,
    tf_static_msg,
)
from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS

# Optical axes (x right, y down, z forward) in a forward-left-up body: columns of R_base_optical.
_R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _transform(rot: np.ndarray, trans: np.ndarray | list[float]) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = trans
    return t


def _quat_z(a: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(a / 2), np.cos(a / 2)])


# A KITTI-like mount: IMU behind/left of the camera, rotated 0.2 rad in yaw and 0.05 in roll.
T_BASE_IMU = _transform(_rz(0.2) @ _rx(0.05), [-0.3, 0.25, 0.9])
T_BASE_CAMERA = _transform(_R_BASE_OPTICAL, [0.8, 0.0, 1.65])


@dataclass(frozen=True)
class ToyBagSpec:
    """Parameters of :func:`write_toy_bag` (stamps start at ``t0_ns``)."""

    frames: int = 8
    width: int = 64
    height: int = 32
    camera_rate_hz: float = 10.0
    imu_rate_hz: float = 100.0
    speed_m_s: float = 10.0
    yaw_rate_rad_s: float = 0.3
    storage: str = "mcap"
    distro: str = "humble"
    compressed: str | None = None  # None: Image rgb8; "png" / "jpeg": CompressedImage
    gap_start_s: float | None = None
    gap_s: float = 0.0
    with_gt: bool = True
    with_gnss: bool = True  # /gnss/velocity at 10 Hz (exact ENU velocity, variance 0.05^2 per axis)
    t0_ns: int = 1_700_000_000_000_000_000
    seed: int = 0


def toy_K(width: int, height: int) -> np.ndarray:
    """Intrinsics of the toy camera (focal = 0.6 width, centred principal point)."""
    f = 0.6 * width
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def toy_pose(spec: ToyBagSpec, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``T_odom_base (T, 4, 4)`` and yaw ``(T,)`` of the circular drive at ``t_s`` seconds."""
    v, w = spec.speed_m_s, spec.yaw_rate_rad_s
    yaw = w * t_s
    out = np.tile(np.eye(4), (t_s.size, 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
    out[:, 0, 3] = v / w * s if w else v * t_s
    out[:, 1, 3] = v / w * (1 - c) if w else 0.0
    return out, yaw


def toy_imu(spec: ToyBagSpec, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact gyro / specific force ``(T, 3)`` of the IMU (body: imu_link)."""
    v, w = spec.speed_m_s, spec.yaw_rate_rad_s
    r_base_imu, p_base_imu = T_BASE_IMU[:3, :3], T_BASE_IMU[:3, 3]
    omega_base = np.array([0.0, 0.0, w])
    # In base axes the base's acceleration is centripetal (0, v w, 0); the IMU point adds
    # omega x (omega x p) (constant omega, no tangential term); gravity is constant in base axes.
    a_imu_base = np.array([0.0, v * w, 0.0]) + np.cross(omega_base, np.cross(omega_base, p_base_imu))
    f_base = a_imu_base + np.array([0.0, 0.0, GRAVITY_M_S2])
    gyro = np.tile(r_base_imu.T @ omega_base, (t_s.size, 1))
    accel = np.tile(r_base_imu.T @ f_base, (t_s.size, 1))
    return gyro, accel


def toy_image(spec: ToyBagSpec, k: int) -> np.ndarray:
    """Seeded smooth noise ``(H, W, 3) uint8`` for frame ``k``."""
    import cv2

    rng = np.random.default_rng(spec.seed * 100_003 + k)
    small = rng.integers(0, 256, size=(max(spec.height // 4, 2), max(spec.width // 4, 2), 3), dtype=np.uint8)
    return cv2.resize(small, (spec.width, spec.height), interpolation=cv2.INTER_LINEAR)


def toy_depth(spec: ToyBagSpec) -> np.ndarray:
    """A ground-plane-like depth ``(H, W) float32`` with the upper third invalid (sky, NaN)."""
    rows = np.arange(spec.height, dtype=np.float32)[:, None]
    depth = np.broadcast_to(2.0 + 60.0 * (1.0 - rows / spec.height), (spec.height, spec.width)).copy()
    depth[: spec.height // 3] = np.nan
    return depth.astype(np.float32)


def write_toy_bag(out_dir: str | os.PathLike[str], spec: ToyBagSpec | None = None) -> Path:
    """Write the toy drive to ``out_dir`` (project schema, see bags/README.md). Returns the path."""
    spec = spec or ToyBagSpec()
    topics, frames = DEFAULT_TOPICS, DEFAULT_FRAMES
    cam_ns = spec.t0_ns + np.round(np.arange(spec.frames) * 1e9 / spec.camera_rate_hz).astype(np.int64)
    duration_s = (spec.frames - 1) / spec.camera_rate_hz
    n_imu = int(np.floor(duration_s * spec.imu_rate_hz + 1e-9)) + 1
    # the IMU starts 20 ms before the first frame and ends 20 ms after the last (phase offset)
    imu_t = np.arange(-2, n_imu + 2) / spec.imu_rate_hz - 0.005
    odom_ns = spec.t0_ns + np.round(imu_t * 1e9).astype(np.int64)
    if spec.gap_start_s is not None:
        imu_t = imu_t[(imu_t < spec.gap_start_s) | (imu_t >= spec.gap_start_s + spec.gap_s)]
    imu_ns = spec.t0_ns + np.round(imu_t * 1e9).astype(np.int64)
    gyro, accel = toy_imu(spec, imu_t)
    K = toy_K(spec.width, spec.height)
    depth = toy_depth(spec)
    events: list[tuple[int, int, str]] = [(int(t), 1, "imu") for t in imu_ns] + [(int(t), 0, "cam") for t in cam_ns]
    if spec.with_gt:
        events += [(int(t), 2, "odom") for t in odom_ns]
    if spec.with_gnss:
        step = max(1, round(spec.imu_rate_hz / 10.0))
        events += [(int(t), 3, "gnss") for t in odom_ns[::step]]
    events.sort()
    with BagWriter(out_dir, storage=spec.storage, distro=spec.distro, overwrite=True) as bag:
        ts = bag.typestore
        bag.write(topics.tf_static, TF_MESSAGE, int(cam_ns[0]), tf_static_msg(
            [(int(cam_ns[0]), frames.base, frames.imu, T_BASE_IMU),
             (int(cam_ns[0]), frames.base, frames.camera, T_BASE_CAMERA)], ts))
        i_imu = k_cam = 0
        for stamp, _, kind in events:
            if kind == "imu":
                bag.write(topics.imu, IMU, stamp, imu_msg(stamp, frames.imu, gyro[i_imu], accel[i_imu], typestore=ts))
                i_imu += 1
                continue
            if kind == "gnss":
                pose, _ = toy_pose(spec, np.array([(stamp - spec.t0_ns) * 1e-9]))
                v_enu = pose[0, :3, :3] @ np.array([spec.speed_m_s, 0.0, 0.0])
                bag.write(topics.gnss_velocity, TWIST_COV, stamp,
                          gnss_velocity_msg(stamp, frames.enu, v_enu, np.full(3, 0.0025), typestore=ts))
                continue
            if kind == "odom":
                pose, yaw = toy_pose(spec, np.array([(stamp - spec.t0_ns) * 1e-9]))
                bag.write(topics.gt_odom, ODOMETRY, stamp, odometry_msg(
                    stamp, frames.odom, frames.base, pose[0, :3, 3], _quat_z(float(yaw[0])),
                    [spec.speed_m_s, 0.0, 0.0], [0.0, 0.0, spec.yaw_rate_rad_s], typestore=ts))
                continue
            rgb = toy_image(spec, k_cam)
            if spec.compressed:
                bag.write(topics.image_compressed, COMPRESSED_IMAGE, stamp,
                          compressed_image_msg(stamp, frames.camera, rgb, fmt=spec.compressed, typestore=ts))
            else:
                bag.write(topics.image, IMAGE, stamp, image_msg(stamp, frames.camera, rgb, ts))
            bag.write(topics.camera_info, CAMERA_INFO, stamp,
                      camera_info_msg(stamp, frames.camera, K, spec.width, spec.height, typestore=ts))
            if spec.with_gt:
                bag.write(topics.gt_depth, IMAGE, stamp, depth_msg(stamp, frames.camera, depth, ts))
            k_cam += 1
    return Path(out_dir)
