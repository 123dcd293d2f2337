"""Lidar projection into a sparse depth image (monodepth2 protocol: the nearest point per pixel)."""

from __future__ import annotations

import numpy as np
import pytest

from dynadepth_core.evaluation.errors import EvaluationError
from dynadepth_core.evaluation.velodyne import project_velodyne

K = np.array([[100.0, 0.0, 20.0], [0.0, 100.0, 10.0], [0.0, 0.0, 1.0]])
# KITTI-like lidar axes: x forward, y left, z up -> camera x right, y down, z forward
T_CAM_VELO = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def test_projection_keeps_the_nearest_point_and_drops_points_behind() -> None:
    pts = np.array(
        [
            [10.0, 0.0, 0.0, 0.5],  # optical axis -> pixel (v=10, u=20), depth 10
            [5.0, 0.0, 0.0, 0.5],  # same pixel, nearer: kept
            [10.0, -1.0, 0.5, 0.5],  # x_cam = 1, y_cam = -0.5 -> u = 30, v = 5
            [-10.0, 0.0, 0.0, 0.5],  # behind the camera
            [10.0, 50.0, 0.0, 0.5],  # outside the image
        ]
    )
    depth = project_velodyne(pts, T_CAM_VELO, K, 20, 40)
    assert depth.shape == (20, 40) and depth.dtype == np.float32
    assert depth[10, 20] == pytest.approx(5.0)
    assert depth[5, 30] == pytest.approx(10.0)
    assert np.isfinite(depth).sum() == 2


def test_projection_rejects_bad_shapes() -> None:
    with pytest.raises(EvaluationError, match=r"\(N, 3\) or \(N, 4\)"):
        project_velodyne(np.ones((3, 2)), T_CAM_VELO, K, 20, 40)
