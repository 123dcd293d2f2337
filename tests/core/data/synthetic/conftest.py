"""Small synthetic drives shared by the tests of dynadepth_core.data.synthetic (module-scoped)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynadepth_core.data.synthetic.drive import DriveConfig, SyntheticDrive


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


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)
