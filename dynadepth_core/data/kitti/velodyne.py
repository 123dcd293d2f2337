"""Velodyne HDL-64 scans of KITTI raw (``velodyne_points/data/*.bin``) as sensor_msgs/PointCloud2."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys.store import Typestore

from dynadepth_core.data.bag_writer import typestore_for

POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
_FLOAT32 = 7  # sensor_msgs/PointField FLOAT32


def read_scan(path: Path) -> np.ndarray | None:
    """(N, 4) float32 x, y, z [m], reflectance; None if missing or not a multiple of 16 bytes."""
    try:
        raw = path.read_bytes()
    except OSError:
        return None
    if len(raw) % 16:
        return None
    return np.frombuffer(raw, dtype=np.float32).reshape(-1, 4)


def point_cloud2_msg(stamp_ns: int, frame_id: str, points: np.ndarray, typestore: Typestore | None = None) -> Any:
    """Unordered cloud (height 1) with float32 fields x, y, z, intensity from ``points (N, 4)``."""
    ts = typestore or typestore_for("humble")
    pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 4)
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    header = ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
    )
    field_t = ts.types["sensor_msgs/msg/PointField"]
    fields = [
        field_t(name=n, offset=4 * i, datatype=_FLOAT32, count=1) for i, n in enumerate(("x", "y", "z", "intensity"))
    ]
    return ts.types[POINT_CLOUD2](
        header=header,
        height=1,
        width=pts.shape[0],
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * pts.shape[0],
        data=pts.view(np.uint8).reshape(-1),
        is_dense=True,
    )


def point_cloud2_to_xyz(msg: Any) -> np.ndarray:
    """(N, 3) float32 x, y, z of a PointCloud2 with float32 x/y/z fields (any point_step)."""
    offsets = {f.name: f.offset for f in msg.fields}
    if not {"x", "y", "z"} <= offsets.keys():
        raise ValueError("PointCloud2 without x, y, z fields")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1, msg.point_step)
    cols = [
        data[:, offsets[k] : offsets[k] + 4].copy().view("<f4" if not msg.is_bigendian else ">f4")[:, 0]
        for k in ("x", "y", "z")
    ]
    return np.stack(cols, -1).astype(np.float32)
