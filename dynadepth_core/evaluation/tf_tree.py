"""A minimal static transform tree: look up ``T_a_b`` between any two frames of ``/tf_static``.

The evaluator needs the camera-from-IMU extrinsics (for the estimator), the camera-from-base
transform (to turn ground-truth odometry of ``base_link`` into camera motion) and the
camera-from-lidar transform (to project velodyne scans). Bags carry them as a chain of parent ->
child transforms; this walks the chain in either direction (breadth-first over the undirected tree).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from dynadepth_core.evaluation.errors import EvaluationError

__all__ = ["StaticTfTree"]


def _inverse(t_ab: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = t_ab[:3, :3].T
    out[:3, 3] = -t_ab[:3, :3].T @ t_ab[:3, 3]
    return out


class StaticTfTree:
    """Static transforms ``T_parent_child`` (child points into the parent) and lookups between frames."""

    def __init__(self) -> None:
        # frame -> {neighbour: T_frame_neighbour}
        self._edges: dict[str, dict[str, np.ndarray]] = {}

    def add(self, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        """Add one transform (frame ids without leading slash); a later one replaces an earlier one."""
        t_pc = np.asarray(T_parent_child, dtype=np.float64)
        if t_pc.shape != (4, 4):
            raise EvaluationError(f"transform {parent} -> {child} must be (4, 4), got {t_pc.shape}")
        parent, child = parent.lstrip("/"), child.lstrip("/")
        self._edges.setdefault(parent, {})[child] = t_pc
        self._edges.setdefault(child, {})[parent] = _inverse(t_pc)

    @property
    def frames(self) -> list[str]:
        """All known frame ids."""
        return sorted(self._edges)

    def has(self, frame: str) -> bool:
        """Whether ``frame`` appears in any transform."""
        return frame.lstrip("/") in self._edges

    def lookup(self, target: str, source: str) -> np.ndarray:
        """``T_target_source`` (4, 4): maps points of ``source`` into ``target``.

        Identity when both names are equal. Raises :class:`EvaluationError` naming the known frames
        when there is no chain between them.
        """
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4)
        # BFS from the target: T_target_frame accumulated along the path.
        seen: dict[str, np.ndarray] = {target: np.eye(4)}
        queue: deque[str] = deque([target])
        while queue:
            frame = queue.popleft()
            for neighbour, t_fn in self._edges.get(frame, {}).items():
                if neighbour not in seen:
                    seen[neighbour] = seen[frame] @ t_fn
                    if neighbour == source:
                        return seen[neighbour]
                    queue.append(neighbour)
        raise EvaluationError(
            f"no /tf_static chain from frame {source!r} to {target!r} "
            f"(known frames: {', '.join(self.frames) or 'none'}); the bag must carry the extrinsics on /tf_static"
        )
