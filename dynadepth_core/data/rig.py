"""Camera-IMU extrinsics ``T_cb`` from a bag's ``/tf_static`` or from a rig YAML file.

``T_cb`` maps IMU-frame (``b``, ROS ``imu_link``) points into the camera optical frame (``c``,
``camera_optical_frame``): ``x_c = T_cb @ x_b`` (conventions.py).

From tf: the static transforms form a tree; ``T_cb = T_base_cam^-1 @ T_base_imu`` where each
``T_base_x`` is the chain of tf transforms from ``base_link`` down to ``x`` (any depth, e.g.
``base_link -> camera_link -> camera_optical_frame``). Only the path between the two frames is
needed, so the camera and IMU may also hang off any common ancestor.

Rig YAML (``config/rig_*.yaml``), one of::

    # either the camera-from-IMU transform directly (4x4, row-major, metres)
    T_cb: [[r00, r01, r02, tx], [r10, ...], [...], [0, 0, 0, 1]]
    # or both sensors' poses in the vehicle frame (what /tf_static carries)
    T_base_imu: [[...], [...], [...], [0, 0, 0, 1]]
    T_base_camera: [[...], [...], [...], [0, 0, 0, 1]]
    # optional: camera - IMU clock offset (t_imu = t_cam + time_offset_s), seconds
    time_offset_s: 0.0

Unknown keys are rejected.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.data.errors import RigError
from dynadepth_core.data.schema import DEFAULT_FRAMES, FrameIds
from dynadepth_core.geometry.so3_np import transform_inverse

_RIG_KEYS = {"T_cb", "T_base_imu", "T_base_camera", "time_offset_s", "name", "description"}


@dataclass(frozen=True)
class Rig:
    """Camera-IMU rig: ``T_cb (4, 4) float64`` and where it came from.

    ``T_base_imu`` / ``T_base_camera`` are set when known (tf or YAML), ``time_offset_ns`` is the
    camera-IMU clock offset from a rig YAML (0 if not given): ``t_imu = t_cam + time_offset_ns``.
    """

    T_cb: np.ndarray
    source: str
    T_base_imu: np.ndarray | None = None
    T_base_camera: np.ndarray | None = None
    time_offset_ns: int = 0


def _check_transform(m: Any, name: str, where: str) -> np.ndarray:
    try:
        arr = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise RigError(f"{where}: {name} is not a numeric 4x4 matrix") from err
    if arr.shape != (4, 4):
        raise RigError(f"{where}: {name} must be 4x4 (row-major list of 4 rows), got shape {arr.shape}")
    rot = arr[:3, :3]
    if not np.all(np.isfinite(arr)) or np.abs(rot @ rot.T - np.eye(3)).max() > 1e-5 or np.linalg.det(rot) < 0:
        raise RigError(f"{where}: the rotation part of {name} is not a proper rotation (R R^T = I, det R = +1)")
    if np.abs(arr[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise RigError(f"{where}: the last row of {name} must be [0, 0, 0, 1]")
    return arr


transform_inverse_np = transform_inverse
"""``T_ab (4, 4)`` -> ``T_ba`` (the numpy SO(3)/SE(3) set, :mod:`dynadepth_core.geometry.so3_np`)."""


class TfTree:
    """Static transforms ``(parent, child, T_parent_child)`` and lookups between any two frames."""

    def __init__(self, transforms: Iterable[tuple[str, str, np.ndarray]] = ()) -> None:
        self.parent_of: dict[str, tuple[str, np.ndarray]] = {}
        for parent, child, t_pc in transforms:
            self.add(parent, child, t_pc)

    def add(self, parent: str, child: str, t_parent_child: np.ndarray) -> None:
        """Add (or replace, like tf) the transform of ``child`` in ``parent``."""
        self.parent_of[child.lstrip("/")] = (parent.lstrip("/"), np.asarray(t_parent_child, dtype=np.float64))

    @property
    def frames(self) -> set[str]:
        """Every frame id seen."""
        return set(self.parent_of) | {p for p, _ in self.parent_of.values()}

    def _to_root(self, frame: str) -> list[tuple[str, np.ndarray]]:
        """``[(frame, I), (parent, T_parent_frame), (grandparent, T_gp_frame), ...]`` up to the root."""
        chain = [(frame, np.eye(4))]
        seen = {frame}
        while chain[-1][0] in self.parent_of:
            parent, t_pc = self.parent_of[chain[-1][0]]
            if parent in seen:
                raise RigError(f"the tf tree has a cycle through {parent!r}: fix the /tf_static transforms")
            seen.add(parent)
            chain.append((parent, t_pc @ chain[-1][1]))
        return chain

    def lookup(self, target: str, source: str) -> np.ndarray:
        """``T_target_source (4, 4)``: maps ``source``-frame points into ``target``."""
        for f in (target, source):
            if f not in self.frames:
                raise RigError(
                    f"frame {f!r} is not in /tf_static (frames there: {', '.join(sorted(self.frames)) or 'none'}); "
                    "set the frame ids (FrameIds) or pass a rig YAML"
                )
        up_t = {f: t for f, t in self._to_root(target)}  # T_ancestor_target
        for anc, t_anc_src in self._to_root(source):
            if anc in up_t:
                return transform_inverse_np(up_t[anc]) @ t_anc_src
        raise RigError(f"frames {target!r} and {source!r} are not connected in /tf_static: add the missing transform")


def rig_from_tf(transforms: Sequence[tuple[str, str, np.ndarray]], frames: FrameIds = DEFAULT_FRAMES) -> Rig:
    """The rig from static transforms (``(parent, child, T_parent_child)``, as from convert.py)."""
    tree = TfTree(transforms)
    t_cb = tree.lookup(frames.camera, frames.imu)
    t_base_imu = tree.lookup(frames.base, frames.imu) if frames.base in tree.frames else None
    t_base_cam = tree.lookup(frames.base, frames.camera) if frames.base in tree.frames else None
    return Rig(T_cb=t_cb, source="/tf_static", T_base_imu=t_base_imu, T_base_camera=t_base_cam)


def load_rig_yaml(path: str | os.PathLike[str]) -> Rig:
    """Read a rig YAML (format in the module docstring)."""
    from dynadepth_core.files import read_yaml_mapping

    p = Path(path)
    data = read_yaml_mapping(p, "rig file", RigError, "with T_cb or T_base_imu + T_base_camera", empty_ok=False)
    unknown = set(data) - _RIG_KEYS
    if unknown:
        raise RigError(f"rig file {p}: unknown key(s) {sorted(unknown)}; allowed: {sorted(_RIG_KEYS)}")
    offset_ns = round(float(data.get("time_offset_s", 0.0)) * 1e9)
    if "T_cb" in data:
        if "T_base_imu" in data or "T_base_camera" in data:
            raise RigError(f"rig file {p}: give either T_cb or T_base_imu + T_base_camera, not both")
        return Rig(T_cb=_check_transform(data["T_cb"], "T_cb", str(p)), source=str(p), time_offset_ns=offset_ns)
    if "T_base_imu" not in data or "T_base_camera" not in data:
        raise RigError(f"rig file {p}: needs T_cb, or both T_base_imu and T_base_camera")
    t_bi = _check_transform(data["T_base_imu"], "T_base_imu", str(p))
    t_bc = _check_transform(data["T_base_camera"], "T_base_camera", str(p))
    return Rig(
        T_cb=transform_inverse_np(t_bc) @ t_bi, source=str(p), T_base_imu=t_bi, T_base_camera=t_bc,
        time_offset_ns=offset_ns,
    )


def rig_to_yaml_text(rig: Rig) -> str:
    """A rig YAML text (T_base_imu + T_base_camera when known, else T_cb), commented."""
    def mat(m: np.ndarray) -> str:
        return "[" + ", ".join("[" + ", ".join(f"{v:.12g}" for v in row) + "]" for row in m) + "]"

    lines = [f"# camera-IMU rig (from {rig.source}); x_c = T_cb @ x_b, metres"]
    if rig.T_base_imu is not None and rig.T_base_camera is not None:
        lines += [f"T_base_imu: {mat(rig.T_base_imu)}", f"T_base_camera: {mat(rig.T_base_camera)}"]
    else:
        lines.append(f"T_cb: {mat(rig.T_cb)}")
    lines.append(f"time_offset_s: {rig.time_offset_ns * 1e-9:.9f}  # t_imu = t_cam + offset")
    return "\n".join(lines) + "\n"
