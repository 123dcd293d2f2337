"""Small synthetic drives shared by the tests of dynadepth_core.data.synthetic (module-scoped)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from dynadepth_core.conventions import GRAVITY_M_S2
from dynadepth_core.data.synthetic.drive import DriveConfig, SyntheticDrive
from dynadepth_core.geometry.warp import inverse_warp
from dynadepth_core.imu.motion import camera_centric_motion
from dynadepth_core.imu.preintegration import preintegrate
from dynadepth_core.imu.types import TrajectoryState


def small_drive(**kw: object) -> SyntheticDrive:
    """A short drive at a small image size (fast to render on 2 cores)."""
    args: dict[str, object] = {"frames": 4, "width": 160, "height": 48, "noise_free_imu": True}
    args.update(kw)
    return SyntheticDrive(DriveConfig(**args))  # type: ignore[arg-type]


def camera_pose(drive: SyntheticDrive, t_s: float) -> np.ndarray:
    """``T_wc (4, 4)`` of the camera at drive time ``t_s``."""
    st = drive.trajectory.state(np.array([t_s]))
    T_wb = np.eye(4)
    T_wb[:3, :3], T_wb[:3, 3] = st.R_wb[0], st.p_wb[0]
    return T_wb @ drive.T_bc


def assert_derivatives_exact(
    st: TrajectoryState, dt: float, atol_v: float, atol_a: float, atol_omega: float
) -> None:
    """Central differences of position, velocity and attitude (samples ``dt`` s apart) match the
    analytic ``v_w``, ``a_w`` and body rate ``omega_b`` (the end samples excluded)."""
    np.testing.assert_allclose(np.gradient(st.p_wb, dt, axis=0)[1:-1], st.v_w[1:-1], atol=atol_v)
    np.testing.assert_allclose(np.gradient(st.v_w, dt, axis=0)[1:-1], st.a_w[1:-1], atol=atol_a)
    dR = np.gradient(st.R_wb, dt, axis=0)
    W = np.einsum("nji,njk->nik", st.R_wb, dR)
    omega_fd = np.stack((W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]), 1)
    np.testing.assert_allclose(omega_fd[1:-1], st.omega_b[1:-1], atol=atol_omega)


def assert_imu_reproduces_gt_relative_pose(drive: SyntheticDrive, max_err_m: float) -> None:
    """The drive's IMU, preintegrated over every frame interval with the true v and g at its start
    (paper Eq. 4-5), gives the true camera translation T_{c_k c_k+1} within ``max_err_m``."""
    imu = drive.imu()
    stamps, times = drive.frame_times()
    T_cb = torch.from_numpy(drive.cfg.rig.T_cb())
    g_w = np.array([0.0, 0.0, GRAVITY_M_S2])
    for k in range(len(stamps) - 1):
        pre = preintegrate(
            imu.stamps_ns, torch.from_numpy(imu.gyro), torch.from_numpy(imu.accel), int(stamps[k]), int(stamps[k + 1])
        )
        st = drive.trajectory.state(np.array([times[k]]))
        R_cw = drive.cfg.rig.T_cb()[:3, :3] @ st.R_wb[0].T
        T = camera_centric_motion(pre, T_cb, torch.from_numpy(R_cw @ st.v_w[0]), torch.from_numpy(R_cw @ g_w)).numpy()
        T_gt = np.linalg.inv(camera_pose(drive, times[k])) @ camera_pose(drive, times[k + 1])
        assert np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < max_err_m


@dataclass(frozen=True)
class GtWarp:
    """Frame k+1 warped into frame k with GT depth and pose (:func:`gt_photometric_warp`)."""

    mask_fraction: float  # pixels with valid depth, inside the image and not occluded in k+1
    l1: float  # mean photometric L1 (0-1 images) over those pixels
    l1_bad: float  # the same with the translation along z wrong by ``dz_bad_m``


def gt_photometric_warp(drive: SyntheticDrive, dz_bad_m: float) -> GtWarp:
    """Render frames 0 and 1 of ``drive``, warp 1 into 0 with GT depth and the true T_{c_k+1 c_k}, and
    again with a motion ``dz_bad_m`` too short (so a test comparing the two can fail)."""
    stamps, times = drive.frame_times()
    f0 = drive.render_frame(0, int(stamps[0]), float(times[0]))
    f1 = drive.render_frame(1, int(stamps[1]), float(times[1]))
    h, w = f0.depth.shape
    T_ck1_ck = torch.from_numpy(np.linalg.inv(camera_pose(drive, times[1])) @ camera_pose(drive, times[0]))
    T_ck1_ck = T_ck1_ck.float()[None]
    K = torch.from_numpy(drive.K).float()[None]
    img0 = torch.from_numpy(f0.rgb).permute(2, 0, 1)[None].float() / 255.0
    img1 = torch.from_numpy(f1.rgb).permute(2, 0, 1)[None].float() / 255.0
    assert 0.0 <= img0.min() and img0.max() <= 1.0
    d0 = torch.from_numpy(np.nan_to_num(f0.depth, nan=0.0))[None, None]
    d1 = torch.from_numpy(np.nan_to_num(f1.depth, nan=0.0))[None, None]
    warped, valid = inverse_warp(img1, d0, T_ck1_ck, K)
    # Occlusion check: the warped depth of frame k+1 at the projection must equal the point's depth in k+1.
    warped_d1, _ = inverse_warp(d1, d0, T_ck1_ck, K, padding_mode="zeros")
    ys, xs = torch.meshgrid(torch.arange(float(h)), torch.arange(float(w)), indexing="ij")
    pts = torch.stack((xs, ys, torch.ones_like(xs)), 0).reshape(3, -1)
    X0 = torch.linalg.inv(K[0]) @ pts * d0.reshape(1, -1)
    z1 = (T_ck1_ck[0, :3, :3] @ X0 + T_ck1_ck[0, :3, 3:])[2].reshape(1, 1, h, w)
    mask = (valid > 0) & (d0 > 0) & ((warped_d1 - z1).abs() < 0.03 * z1)
    l1 = (warped - img0).abs().mean(1, keepdim=True)[mask].mean().item()
    T_bad = T_ck1_ck.clone()
    T_bad[0, 2, 3] += dz_bad_m
    bad, valid_bad = inverse_warp(img1, d0, T_bad, K)
    m2 = mask & (valid_bad > 0)
    l1_bad = (bad - img0).abs().mean(1, keepdim=True)[m2].mean().item()
    return GtWarp(mask.float().mean().item(), l1, l1_bad)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)
