"""Simulated intervals for the EKF tests: truth, noisy IMU, noisy pose measurements (numpy -> torch).

Uses the project's simulated IMU (:mod:`dynadepth_core.imu.simulate`); the rig is KITTI-like
(IMU x forward / z up, camera optical z forward) with a lever arm, so R_cb and p_cb both matter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dynadepth_core.ekf import EkfConfig
from dynadepth_core.imu import ImuInterval, ImuNoise, SinusoidTrajectory, imu_from_trajectory
from dynadepth_core.imu.simulate import GRAVITY_W

FIELDS = ("stamps_ns", "gyro", "accel", "mask")
FRAME_DT_NS = 100_000_000  # 10 Hz camera
IMU_DT_NS = 10_000_000  # 100 Hz IMU


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def rig_T_cb() -> np.ndarray:
    """IMU -> camera extrinsics (4,4): optical axes from a forward-left-up IMU, slightly tilted."""
    R_cb = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]) @ _rot(1, 0.03) @ _rot(2, -0.02)
    T = np.eye(4)
    T[:3, :3] = R_cb
    T[:3, 3] = [0.05, -0.8, 1.1]
    return T


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a (..., 3, 3) rotation well away from pi (test helper)."""
    w = 0.5 * np.stack((R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]), -1)
    s = np.linalg.norm(w, axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1)
    theta = np.arctan2(s, c)
    factor = np.where(s < 1e-12, 1.0, theta / np.where(s < 1e-12, 1.0, s))
    return w * factor[..., None]


@dataclass
class SimBatch:
    """B simulated intervals. Tensors float64; truth in numpy."""

    interval: ImuInterval
    T_cb: torch.Tensor
    v_ck: torch.Tensor  # given (noisy) velocity at t_k in c_k
    g_ck: torch.Tensor  # given (noisy) gravity in c_k
    meas_phi: torch.Tensor
    meas_p: torch.Tensor
    meas_cov: torch.Tensor
    true_T_ck_ck1: np.ndarray  # (B,4,4)
    true_v_ck: np.ndarray  # (B,3) at t_k
    true_v_ck1: np.ndarray  # (B,3) at t_k+1 in c_k+1
    true_g_ck1: np.ndarray
    true_bias_gyro: np.ndarray
    true_bias_accel: np.ndarray


def drive() -> SinusoidTrajectory:
    """A car-like 10 m/s drive with sway, bounce and yaw; stronger rotation than the default."""
    return SinusoidTrajectory(
        amp_p=np.array([0.8, 0.5, 0.05]),
        freq_p=np.array([0.25, 0.35, 0.6]),
        amp_r=np.array([0.02, 0.03, 0.4]),
        freq_r=np.array([0.7, 0.5, 0.12]),
    )


def truth_camera(traj: SinusoidTrajectory, stamps_ns: np.ndarray, T_cb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T_w_c (M,4,4), v_w (M,3)) of the camera at ``stamps_ns`` (M,)."""
    st = traj.state(stamps_ns * 1e-9)
    T_bc = np.linalg.inv(T_cb)
    T_wb = np.stack([_pose(R, p) for R, p in zip(st.R_wb, st.p_wb)])
    return T_wb @ T_bc, st.v_w


def measure(
    true_T: np.ndarray, rng: np.random.Generator, std_rot: float, std_pos: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Noisy [Log R, p] of ``true_T (B,4,4)`` with a per-item random diagonal covariance."""
    b = true_T.shape[0]
    scale = rng.uniform(0.5, 2.0, size=(b, 1))
    var = np.concatenate((np.full((b, 3), std_rot**2), np.full((b, 3), std_pos**2)), 1) * scale
    noise = rng.standard_normal((b, 6)) * np.sqrt(var)
    phi = log_so3(true_T[:, :3, :3]) + noise[:, :3]
    p = true_T[:, :3, 3] + noise[:, 3:]
    return torch.from_numpy(phi), torch.from_numpy(p), torch.diag_embed(torch.from_numpy(var))


def simulate_intervals(
    n: int,
    rng: np.random.Generator,
    noise: ImuNoise,
    config: EkfConfig,
    std_rot: float,
    std_pos: float,
    samples: int = 11,
) -> SimBatch:
    """n independent intervals of ``samples`` IMU samples at 100 Hz (stamps exactly at the frames).

    The given v, g and the true biases are drawn from the config's initial variances around the
    truth / zero, so the filter's P0 is the true initial uncertainty.
    """
    traj, T_cb = drive(), rig_T_cb()
    stamps, gyro, accel, true_T, v_true, v1, g1, g0, bgs, bas = ([] for _ in range(10))
    for _ in range(n):
        t0 = int(rng.integers(0, 50_000)) * 1_000_000
        st_ns = t0 + np.arange(samples, dtype=np.int64) * IMU_DT_NS
        bg = rng.standard_normal(3) * np.sqrt(config.var_bias_gyro)
        ba = rng.standard_normal(3) * np.sqrt(config.var_bias_accel)
        imu = imu_from_trajectory(traj.state(st_ns * 1e-9), noise, rng, bias_gyro0=bg, bias_accel0=ba)
        T_wc, v_w = truth_camera(traj, st_ns[[0, -1]], T_cb)
        T_rel = np.linalg.inv(T_wc[0]) @ T_wc[1]
        stamps.append(imu.stamps_ns)
        gyro.append(imu.gyro)
        accel.append(imu.accel)
        true_T.append(T_rel)
        v_true.append(T_wc[0, :3, :3].T @ v_w[0])
        v1.append(T_wc[1, :3, :3].T @ v_w[1])
        g1.append(T_wc[1, :3, :3].T @ GRAVITY_W)
        g0.append(T_wc[0, :3, :3].T @ GRAVITY_W)
        bgs.append(imu.bias_gyro[-1])
        bas.append(imu.bias_accel[-1])
    true_T_a = np.stack(true_T)
    g_ck = np.stack(g0)
    v_given = np.stack(v_true) + rng.standard_normal((n, 3)) * np.sqrt(config.var_vel)
    g_given = g_ck + rng.standard_normal((n, 3)) * np.sqrt(config.var_grav)
    phi, p, cov = measure(true_T_a, rng, std_rot, std_pos)
    interval = ImuInterval(
        torch.from_numpy(np.stack(stamps)),
        torch.from_numpy(np.stack(gyro)),
        torch.from_numpy(np.stack(accel)),
        torch.ones(n, samples, dtype=torch.bool),
    )
    return SimBatch(
        interval, torch.from_numpy(T_cb), torch.from_numpy(v_given), torch.from_numpy(g_given), phi, p, cov,
        true_T_a, np.stack(v_true), np.stack(v1), np.stack(g1), np.stack(bgs), np.stack(bas),
    )


def pose_error(T_est: torch.Tensor, true_T: np.ndarray) -> np.ndarray:
    """``[Log R_true - Log R_est, p_true - p_est]`` (B,6): the coordinates of ``cov_pose``."""
    T = T_est.detach().cpu().double().numpy()
    return np.concatenate((log_so3(true_T[:, :3, :3]) - log_so3(T[:, :3, :3]), true_T[:, :3, 3] - T[:, :3, 3]), 1)


def nees(err: np.ndarray, cov: torch.Tensor) -> np.ndarray:
    """``e^T C^-1 e`` per item (B,)."""
    C = cov.detach().cpu().double().numpy()
    return np.einsum("bi,bi->b", err, np.linalg.solve(C, err[..., None])[..., 0])


def chi2_band(dof_per_item: int, n: int, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided ``prob`` band of the mean NEES over n items (chi^2 with n*dof degrees of freedom)."""
    from scipy.stats import chi2

    lo, hi = chi2.ppf([(1 - prob) / 2, (1 + prob) / 2], dof_per_item * n)
    return float(lo / n), float(hi / n)


@dataclass
class SimDrive:
    """A continuous drive: K frame intervals of one IMU stream (batch of 1 per interval)."""

    intervals: list[ImuInterval]
    T_cb: torch.Tensor
    v_ck0: torch.Tensor  # (1,3) given initial velocity
    g_ck0: torch.Tensor  # (1,3) given initial gravity
    meas_phi: torch.Tensor  # (K,3) or (K,m,3) batched
    meas_p: torch.Tensor  # (K,3) / (K,m,3)
    meas_cov: torch.Tensor  # (K,6,6) / (K,m,6,6)
    true_T_ck_ck1: np.ndarray  # (K,4,4) / (K,m,4,4)
    true_v_ck1: np.ndarray  # (K,3) / (K,m,3) in c_k+1 axes


def simulate_drive(
    duration_s: float,
    rng: np.random.Generator,
    noise: ImuNoise,
    config: EkfConfig,
    std_rot: float,
    std_pos: float,
) -> SimDrive:
    """``duration_s`` of the drive at 10 Hz camera / 100 Hz IMU, one noisy, bias-drifting stream."""
    traj, T_cb = drive(), rig_T_cb()
    n_frames = round(duration_s * 1e9 / FRAME_DT_NS)
    per = FRAME_DT_NS // IMU_DT_NS
    stamps = np.arange(n_frames * per + 1, dtype=np.int64) * IMU_DT_NS + 1_000_000_000
    bg0 = rng.standard_normal(3) * np.sqrt(config.var_bias_gyro)
    ba0 = rng.standard_normal(3) * np.sqrt(config.var_bias_accel)
    imu = imu_from_trajectory(traj.state(stamps * 1e-9), noise, rng, bias_gyro0=bg0, bias_accel0=ba0)
    frame_stamps = stamps[::per]
    T_wc, v_w = truth_camera(traj, frame_stamps, T_cb)
    true_T = np.linalg.inv(T_wc[:-1]) @ T_wc[1:]
    v_c = np.einsum("kji,kj->ki", T_wc[:, :3, :3], v_w)
    g_c0 = T_wc[0, :3, :3].T @ GRAVITY_W
    intervals = []
    for k in range(n_frames):
        sl = slice(k * per, (k + 1) * per + 1)
        intervals.append(
            ImuInterval(
                torch.from_numpy(imu.stamps_ns[sl])[None],
                torch.from_numpy(imu.gyro[sl])[None],
                torch.from_numpy(imu.accel[sl])[None],
                torch.ones(1, per + 1, dtype=torch.bool),
            )
        )
    phi, p, cov = measure(true_T, rng, std_rot, std_pos)
    v0 = v_c[0] + rng.standard_normal(3) * np.sqrt(config.var_vel)
    g0 = g_c0 + rng.standard_normal(3) * np.sqrt(config.var_grav)
    return SimDrive(
        intervals, torch.from_numpy(T_cb), torch.from_numpy(v0)[None], torch.from_numpy(g0)[None],
        phi, p, cov, true_T, v_c[1:],
    )


def simulate_drives(
    m: int,
    duration_s: float,
    rng: np.random.Generator,
    noise: ImuNoise,
    config: EkfConfig,
    std_rot: float,
    std_pos: float,
) -> SimDrive:
    """m independent drives batched: intervals (m, N) per frame, truth (K, m, ...)."""
    ds = [simulate_drive(duration_s, rng, noise, config, std_rot, std_pos) for _ in range(m)]
    intervals = [
        ImuInterval(*(torch.cat([getattr(d.intervals[k], f) for d in ds]) for f in FIELDS))
        for k in range(len(ds[0].intervals))
    ]
    return SimDrive(
        intervals,
        ds[0].T_cb,
        torch.cat([d.v_ck0 for d in ds]),
        torch.cat([d.g_ck0 for d in ds]),
        torch.stack([d.meas_phi for d in ds], 1),
        torch.stack([d.meas_p for d in ds], 1),
        torch.stack([d.meas_cov for d in ds], 1),
        np.stack([d.true_T_ck_ck1 for d in ds], 1),
        np.stack([d.true_v_ck1 for d in ds], 1),
    )
