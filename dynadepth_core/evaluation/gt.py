"""Ground truth for evaluation: camera poses from odometry, and depth images matched to frames.

* :class:`GroundTruthTrajectory` holds the ``nav_msgs/Odometry`` poses ``T_w_child`` of a bag
  (``/ground_truth/odom``) and returns the camera pose ``T_w_c(t) = T_w_child(t) T_child_c`` at any
  stamp inside its span (linear interpolation of the position, slerp of the rotation), so the
  ground-truth relative motion of an interval is ``T_ck_ck1 = inv(T_w_ck) T_w_ck1``.
* :class:`StampMatcher` pairs predictions and ground-truth depth by stamp within a tolerance
  (lidar scans and camera frames are not stamped identically on KITTI), with bounded memory.
* :func:`read_depth_png` reads a KITTI depth-benchmark ground-truth PNG (16-bit, metres x 256,
  0 = no measurement; Uhrig et al., 3DV 2017, the devkit's ``depth_read``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from dynadepth_core.evaluation.errors import EvaluationError

__all__ = ["KITTI_DEPTH_PNG_SCALE", "GroundTruthTrajectory", "StampMatcher", "read_depth_png"]

KITTI_DEPTH_PNG_SCALE = 256.0
"""KITTI depth PNGs store ``round(depth_m * 256)`` as uint16; 0 means no measurement."""


@dataclass
class GroundTruthTrajectory:
    """Odometry poses ``T_w_child`` (child = ``child_frame_id``) and the child -> camera extrinsics."""

    stamps_ns: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    child_frame: str = ""
    T_child_cam: np.ndarray = field(default_factory=lambda: np.eye(4))

    def add(self, stamp_ns: int, T_w_child: np.ndarray) -> None:
        """Append one pose (stamps must increase; a repeated or older stamp is ignored)."""
        if self.stamps_ns and stamp_ns <= self.stamps_ns[-1]:
            return
        self.stamps_ns.append(int(stamp_ns))
        self.poses.append(np.asarray(T_w_child, dtype=np.float64))

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def camera_poses(self, stamps_ns: list[int] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(T_w_c (M, 4, 4), valid (M,) bool)`` at the given stamps; invalid outside the span."""
        query = np.asarray(stamps_ns, dtype=np.int64)
        out = np.tile(np.eye(4), (len(query), 1, 1))
        if len(self) < 2:
            return out, np.zeros(len(query), dtype=bool)
        ref = np.asarray(self.stamps_ns, dtype=np.int64)
        valid = (query >= ref[0]) & (query <= ref[-1])
        if not valid.any():
            return out, valid
        t0 = ref[0]
        ref_s = (ref - t0).astype(np.float64) * 1e-9
        q_s = (query[valid] - t0).astype(np.float64) * 1e-9
        poses = np.stack(self.poses)
        rot = Slerp(ref_s, Rotation.from_matrix(poses[:, :3, :3]))(q_s).as_matrix()
        pos = np.stack([np.interp(q_s, ref_s, poses[:, i, 3]) for i in range(3)], axis=-1)
        t_w_child = np.tile(np.eye(4), (len(q_s), 1, 1))
        t_w_child[:, :3, :3] = rot
        t_w_child[:, :3, 3] = pos
        out[valid] = t_w_child @ self.T_child_cam
        return out, valid


@dataclass
class StampMatcher:
    """Pair items of two streams ("pred" and "gt") whose stamps differ by at most ``tolerance_ns``.

    ``add_pred`` / ``add_gt`` return the matched ``(pred_item, gt_item)`` or ``None``. Unmatched
    items older than the newest stamp by more than ``horizon_ns`` are dropped (counted).
    """

    tolerance_ns: int = 1_000_000
    horizon_ns: int = 5_000_000_000
    _preds: dict[int, Any] = field(default_factory=dict)
    _gts: dict[int, Any] = field(default_factory=dict)
    dropped_preds: int = 0
    dropped_gts: int = 0

    def _take(self, pool: dict[int, Any], stamp_ns: int) -> Any | None:
        near = [s for s in pool if abs(s - stamp_ns) <= self.tolerance_ns]
        if not near:
            return None
        return pool.pop(min(near, key=lambda s: abs(s - stamp_ns)))

    def _purge(self, newest_ns: int) -> None:
        for pool, name in ((self._preds, "dropped_preds"), (self._gts, "dropped_gts")):
            old = [s for s in pool if s < newest_ns - self.horizon_ns]
            for s in old:
                del pool[s]
            setattr(self, name, getattr(self, name) + len(old))

    def add_pred(self, stamp_ns: int, item: Any) -> tuple[Any, Any] | None:
        """Offer a prediction; returns ``(item, gt)`` when a ground truth is waiting."""
        gt = self._take(self._gts, stamp_ns)
        if gt is not None:
            return item, gt
        self._preds[int(stamp_ns)] = item
        self._purge(stamp_ns)
        return None

    def add_gt(self, stamp_ns: int, item: Any) -> tuple[Any, Any] | None:
        """Offer a ground truth; returns ``(pred, item)`` when a prediction is waiting."""
        pred = self._take(self._preds, stamp_ns)
        if pred is not None:
            return pred, item
        self._gts[int(stamp_ns)] = item
        self._purge(stamp_ns)
        return None

    def finish(self) -> None:
        """Count what is left unmatched at the end of the stream."""
        self.dropped_preds += len(self._preds)
        self.dropped_gts += len(self._gts)
        self._preds.clear()
        self._gts.clear()


def check_gt_available(depth_images: int, odom_poses: int, bag: str) -> None:
    """Raise when the bag has neither ground-truth depth nor ground-truth odometry."""
    if depth_images == 0 and odom_poses == 0:
        raise EvaluationError(
            f"bag {bag} has no ground truth: need a depth image or PointCloud2 topic (--gt-topic) and/or "
            "/ground_truth/odom (nav_msgs/Odometry)"
        )


def read_depth_png(path: str | os.PathLike[str]) -> np.ndarray:
    """A KITTI 16-bit depth PNG -> (H, W) float32 depth [m], NaN where the PNG holds 0 (no point).

    ``depth_m = value / 256`` (exact in float32: 16-bit values over a power of two). An 8-bit,
    colour or unreadable file is refused: it is not the benchmark's ground truth (a visualisation
    or a wrong path).
    """
    import cv2

    raw = cv2.imread(os.fspath(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise EvaluationError(f"cannot read depth PNG {path}: check the path (a KITTI 16-bit ground-truth PNG)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise EvaluationError(
            f"{path} is {raw.dtype} with shape {raw.shape}, not a KITTI depth PNG (16-bit, one channel, "
            "metres x 256): pass the benchmark's groundtruth/velodyne_raw PNG, not a colour visualisation"
        )
    depth = raw.astype(np.float32) / np.float32(KITTI_DEPTH_PNG_SCALE)
    depth[raw == 0] = np.nan
    return depth
