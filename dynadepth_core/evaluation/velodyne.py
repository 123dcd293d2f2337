"""Sparse ground-truth depth from lidar scans (monodepth2's KITTI protocol).

When a bag holds no ground-truth depth image, ``dynadepth eval`` projects the velodyne scan of each
frame into the (rectified) camera, as monodepth2's ``generate_depth_map`` does for the Eigen split:
transform the points into the camera, keep those in front of it, project with K, round to the
nearest pixel, keep what falls inside the image and, where several points land on the same pixel,
keep the **nearest** one. The Garg crop and the 1e-3..80 m caps are applied later by the metrics.

Differences from monodepth2, on purpose: pixel indices are 0-based with pixel centres at integer
coordinates (``round(u)``; monodepth2 subtracts 1 after rounding because the KITTI devkit is
1-based MATLAB), points are kept by ``z_cam > 0`` rather than ``x_velo >= 0``, and invalid pixels
are NaN (our depth-image convention) rather than 0.

:func:`read_velodyne_bin` reads a raw KITTI scan file (``velodyne_points/data/*.bin``) for
``dynadepth eval --image ... --velodyne SCAN.bin`` (:mod:`.image_eval`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.evaluation.errors import EvaluationError

__all__ = ["pointcloud2_xyz", "project_velodyne", "read_velodyne_bin"]

_MIN_Z_M = 1e-3


def project_velodyne(
    points_velo: Any,
    T_cam_velo: Any,
    K: Any,
    height: int,
    width: int,
) -> np.ndarray:
    """Project lidar points into a sparse depth image.

    points_velo: (N, 3) or (N, 4) (x, y, z[, reflectance]) in the lidar frame, metres;
    T_cam_velo: (4, 4) maps lidar points into the camera optical frame (for KITTI: R_rect_00 and
    the P_rect offset included); K: (3, 3) camera intrinsics at the (height, width) resolution.
    Returns depth (height, width) float32 metres along the optical axis, NaN where no point fell.
    """
    pts = np.asarray(points_velo, dtype=np.float64)
    t_cam_velo = np.asarray(T_cam_velo, dtype=np.float64)
    k_mat = np.asarray(K, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise EvaluationError(f"lidar points must be (N, 3) or (N, 4), got shape {pts.shape}")
    if t_cam_velo.shape != (4, 4) or k_mat.shape != (3, 3):
        raise EvaluationError(f"T_cam_velo must be (4, 4) and K (3, 3), got {t_cam_velo.shape} and {k_mat.shape}")
    if height <= 0 or width <= 0:
        raise EvaluationError(f"image size must be positive, got {height}x{width}")
    depth = np.full((height, width), np.inf)
    xyz = pts[:, :3]
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    x_cam = xyz @ t_cam_velo[:3, :3].T + t_cam_velo[:3, 3]
    x_cam = x_cam[x_cam[:, 2] > _MIN_Z_M]
    if len(x_cam):
        uvw = x_cam @ k_mat.T
        u = np.rint(uvw[:, 0] / uvw[:, 2]).astype(np.int64)
        v = np.rint(uvw[:, 1] / uvw[:, 2]).astype(np.int64)
        inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        # np.minimum.at keeps the nearest of several points on one pixel (monodepth2's duplicate rule).
        np.minimum.at(depth, (v[inside], u[inside]), x_cam[inside, 2])
    depth[~np.isfinite(depth)] = np.nan
    return depth.astype(np.float32)


def read_velodyne_bin(path: str | os.PathLike[str]) -> np.ndarray:
    """A KITTI Velodyne scan file -> (N, 4) float32 x, y, z [m] (lidar frame), reflectance."""
    from dynadepth_core.data.kitti.velodyne import read_scan

    scan = read_scan(Path(path))
    if scan is None:
        raise EvaluationError(
            f"cannot read lidar scan {path}: need a KITTI velodyne .bin (float32 x, y, z, reflectance; "
            "size a multiple of 16 bytes)"
        )
    if not len(scan):
        raise EvaluationError(f"lidar scan {path} is empty: no ground truth in it")
    return scan


_POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def pointcloud2_xyz(msg: Any) -> np.ndarray:
    """(N, 3) float64 x, y, z of a ``sensor_msgs/PointCloud2`` (any point layout, NaN points dropped)."""
    fields = {f.name: f for f in msg.fields}
    missing = [name for name in ("x", "y", "z") if name not in fields]
    if missing:
        raise EvaluationError(f"PointCloud2 has no field(s) {missing}: need x, y, z to project lidar depth")
    endian = ">" if msg.is_bigendian else "<"
    dtype = np.dtype(
        {
            "names": ["x", "y", "z"],
            "formats": [endian + _POINTFIELD_DTYPES[fields[n].datatype] for n in ("x", "y", "z")],
            "offsets": [fields[n].offset for n in ("x", "y", "z")],
            "itemsize": msg.point_step,
        }
    )
    row_bytes = msg.width * msg.point_step
    data = bytes(msg.data)
    if msg.row_step != row_bytes:  # padded rows: drop the padding at the end of each row
        data = b"".join(data[r * msg.row_step : r * msg.row_step + row_bytes] for r in range(msg.height))
    rows = np.frombuffer(data, dtype=dtype, count=msg.width * msg.height)
    xyz = np.stack([rows["x"], rows["y"], rows["z"]], axis=-1).astype(np.float64)
    return xyz[np.isfinite(xyz).all(axis=1)]
