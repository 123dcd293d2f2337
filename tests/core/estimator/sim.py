"""Simulated camera + IMU streams and a stub model with known outputs, for the estimator tests.

The stub model reads the frame index encoded in the image (every pixel = index) and returns the
ground-truth relative pose (a "perfect" pose net) and v/g, so fusion can be checked against truth
without training anything.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.imu import SinusoidTrajectory, imu_from_trajectory, sample_stamps_ns
from dynadepth_core.nets import PoseOutput

# FLU body -> optical camera (x right, y down, z forward), mounted 5 cm ahead, 10 cm up.
T_CB = np.array(
    [[0.0, -1.0, 0.0, 0.02], [0.0, 0.0, -1.0, 0.10], [1.0, 0.0, 0.0, -0.05], [0.0, 0.0, 0.0, 1.0]]
)
K_TEST = np.array([[60.0, 0.0, 64.0], [0.0, 60.0, 32.0], [0.0, 0.0, 1.0]])


def inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


@dataclass
class SimStream:
    """frame stamps (F,) ns; imu stamps (M,), gyro, accel (M, 3); GT per frame."""

    frame_ns: np.ndarray
    imu_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    T_w_b: np.ndarray  # (F, 4, 4) IMU pose per frame
    T_ck_ck1: np.ndarray  # (F, 4, 4); [k] = motion from frame k-1 to k (identity at 0)
    v_ck: np.ndarray  # (F, 3) IMU velocity at frame k in c_k axes
    g_ck: np.ndarray  # (F, 3) gravity (up) in c_k axes


def simulate(n_frames: int = 8, cam_hz: float = 10.0, imu_hz: float = 200.0, t0_ns: int = 1_000_000_000,
             speed: float = 2.0, traj: SinusoidTrajectory | None = None) -> SimStream:
    """A drive of ``traj`` (default: the car-like sinusoid at ``speed`` along world x)."""
    traj = traj or SinusoidTrajectory(v_w0=np.array([speed, 0.0, 0.0]))
    frame_ns = t0_ns + np.round(np.arange(n_frames) * 1e9 / cam_hz).astype(np.int64)
    imu_ns = sample_stamps_ns(t0_ns - 200_000_000, int(frame_ns[-1]) + 200_000_000, imu_hz)
    samples = imu_from_trajectory(traj.state((imu_ns - t0_ns) * 1e-9), stamp_offset_ns=t0_ns)
    st = traj.state((frame_ns - t0_ns) * 1e-9)
    T_w_b = np.tile(np.eye(4), (n_frames, 1, 1))
    T_w_b[:, :3, :3], T_w_b[:, :3, 3] = st.R_wb, st.p_wb
    T_w_c = T_w_b @ inv(T_CB)
    T_rel = np.tile(np.eye(4), (n_frames, 1, 1))
    for k in range(1, n_frames):
        T_rel[k] = inv(T_w_c[k - 1]) @ T_w_c[k]
    R_cw = np.einsum("ij,njk->nik", T_CB[:3, :3], st.R_wb.transpose(0, 2, 1))
    v_ck = np.einsum("nij,nj->ni", R_cw, st.v_w)
    g_ck = np.einsum("nij,j->ni", R_cw, np.array([0.0, 0.0, GRAVITY_M_S2]))
    return SimStream(frame_ns, samples.stamps_ns, samples.gyro, samples.accel, T_w_b, T_rel, v_ck, g_ck)


def index_image(k: int, h: int = 64, w: int = 128) -> np.ndarray:
    """An image whose every pixel encodes the frame index (read back by :class:`StubModel`)."""
    return np.full((h, w, 3), k, dtype=np.uint8)


class StubModel(nn.Module):
    """Depth = 5 m everywhere; pose = GT (from the frame indices in the images) with a given cov."""

    def __init__(self, sim: SimStream, meas_std: tuple[float, float] = (1e-3, 1e-2),
                 input_size: tuple[int, int] = (64, 128), pose_bias: np.ndarray | None = None) -> None:
        super().__init__()
        self.sim = sim
        self.input_size = input_size
        self.cov = np.diag([meas_std[0] ** 2] * 3 + [meas_std[1] ** 2] * 3)
        self.pose_bias = np.zeros(3) if pose_bias is None else pose_bias
        self.dummy = nn.Parameter(torch.zeros(1))
        self.pose_calls: list[tuple[int, int]] = []

    @staticmethod
    def _index(img: torch.Tensor) -> int:
        return round(float(img[0, 0, 0, 0]) * 255.0)

    def predict_depth(self, img: torch.Tensor) -> torch.Tensor:
        return torch.full((img.shape[0], 1, *img.shape[-2:]), 5.0) + self.dummy * 0

    def pose(self, img_a: torch.Tensor, img_b: torch.Tensor) -> PoseOutput:
        a, b = self._index(img_a), self._index(img_b)
        self.pose_calls.append((a, b))
        T = np.eye(4)
        for k in range(a + 1, b + 1):
            T = T @ self.sim.T_ck_ck1[k]
        rot = torch.from_numpy(T[:3, :3].copy())
        from dynadepth_core.geometry.so3 import so3_log

        phi = so3_log(rot).float()[None]
        trans = torch.from_numpy(T[:3, 3] + self.pose_bias).float()[None]
        return PoseOutput(phi, trans, torch.from_numpy(self.cov).float()[None])

    def velocity_gravity(self, img_a: torch.Tensor, img_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a = self._index(img_a)
        return torch.from_numpy(self.sim.v_ck[a]).float()[None], torch.from_numpy(self.sim.g_ck[a]).float()[None]


def feed_stream(
    est: object,
    sim: SimStream,
    frames: list[int] | None = None,
    imu: bool = True,
    gnss: list[tuple[int, np.ndarray]] | None = None,
    gnss_var: float = 0.05**2,
) -> list:
    """Feed IMU, images and optional GNSS velocity epochs ``(stamp_ns, v_enu)`` in stamp order (like
    replay), poll after each IMU; returns all results."""
    from dynadepth_core.estimator import Estimator

    assert isinstance(est, Estimator)
    frames = list(range(len(sim.frame_ns))) if frames is None else frames
    events: list[tuple[int, int, int]] = [(int(sim.frame_ns[k]), 1, k) for k in frames]
    if imu:
        events += [(int(t), 0, i) for i, t in enumerate(sim.imu_ns)]
    gnss = gnss or []
    events += [(int(t), 2, j) for j, (t, _) in enumerate(gnss)]
    events.sort()
    out = []
    for stamp, kind, i in events:
        if kind == 0:
            est.feed_imu(stamp, sim.gyro[i], sim.accel[i])
            out += est.poll()
        elif kind == 2:
            est.feed_gnss(stamp, gnss[i][1], np.full(3, gnss_var))
        else:
            out += est.feed_image(stamp, index_image(i), K_TEST)
    return out + est.flush()
