"""A preview strip: a few frames of a drive above their colour-mapped GT depth (one PNG).

Depth is shown on a log scale (near = bright/yellow, far = dark/purple, invalid = black) over a
fixed 2-80 m range so strips of different drives compare.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from dynadepth_core.data.synthetic.drive import Frame

# A magma-like ramp: control points (position, RGB) interpolated linearly.
_RAMP = np.array(
    [
        [0.00, 0.00, 0.00, 0.02],
        [0.15, 0.10, 0.05, 0.30],
        [0.35, 0.45, 0.08, 0.50],
        [0.55, 0.78, 0.20, 0.42],
        [0.75, 0.97, 0.50, 0.25],
        [1.00, 0.99, 0.95, 0.60],
    ]
)


def colorize_depth(depth: np.ndarray, min_m: float = 2.0, max_m: float = 80.0) -> np.ndarray:
    """``depth (H, W)`` metres (NaN invalid) -> ``(H, W, 3) uint8`` (log-depth colour ramp)."""
    d = np.clip(np.nan_to_num(depth, nan=max_m), min_m, max_m)
    x = 1.0 - np.log(d / min_m) / np.log(max_m / min_m)
    rgb = np.stack([np.interp(x, _RAMP[:, 0], _RAMP[:, c]) for c in (1, 2, 3)], -1)
    rgb[~np.isfinite(depth)] = 0.0
    return (rgb * 255).astype(np.uint8)


class PreviewCollector:
    """Keeps ``n`` evenly spaced frames of a drive of ``total`` frames and saves them as one PNG."""

    def __init__(self, total: int, n: int = 4) -> None:
        n = max(1, min(n, total))
        self.keep = {round(i * (total - 1) / max(1, n - 1)) for i in range(n)}
        self.tiles: list[tuple[int, np.ndarray, np.ndarray]] = []

    def add_frame(self, fr: Frame) -> None:
        """Remember frame ``fr`` if it is one of the kept ones."""
        if fr.index in self.keep:
            self.tiles.append((fr.index, fr.rgb.copy(), colorize_depth(fr.depth)))

    def image(self) -> np.ndarray:
        """The strip (rows: RGB, depth; one column per kept frame) as (H', W', 3) uint8."""
        tiles = sorted(self.tiles, key=lambda t: t[0])
        gap = 4
        cols = [np.concatenate((rgb, np.full((gap, *rgb.shape[1:]), 255, np.uint8), dep), 0) for _, rgb, dep in tiles]
        h = cols[0].shape[0]
        parts: list[np.ndarray] = []
        for c in cols:
            parts += [c, np.full((h, gap, 3), 255, np.uint8)]
        return np.concatenate(parts[:-1], 1) if len(cols) > 1 else cols[0]

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the PNG atomically (temp file + rename)."""
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".png", dir=out.parent)
        os.close(fd)
        try:
            Image.fromarray(self.image()).save(tmp, format="PNG")
            os.replace(tmp, out)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return out


def style_sheet(
    seeds: list[int],
    width: int = 640,
    height: int = 192,
    t_s: float = 3.0,
    columns: int = 2,
    world: str = "default",
    motion: str = "vehicle",
    depth: bool = True,
) -> np.ndarray:
    """One frame (at drive time ``t_s``; with ``t_s < 0`` a different time per seed in 2-13 s) of
    each seed of ``world`` with its GT depth below (``depth``), in a grid (uint8)."""
    from dynadepth_core.data.synthetic.drive import DriveConfig, SyntheticDrive

    gap = 4
    tiles = []
    for seed in seeds:
        when = t_s if t_s >= 0 else 2.0 + ((seed * 3.7) % 11.0)
        cfg = DriveConfig(seed=seed, frames=int(when * 10) + 3, width=width, height=height, world=world, motion=motion)
        fr = SyntheticDrive(cfg).render_frame(0, 0, when)
        tile = fr.rgb
        if depth:
            tile = np.concatenate((fr.rgb, np.full((gap, width, 3), 255, np.uint8), colorize_depth(fr.depth)), 0)
        tiles.append(tile)
    rows = []
    for i in range(0, len(tiles), columns):
        row = tiles[i : i + columns]
        row += [np.full_like(tiles[0], 255)] * (columns - len(row))
        parts: list[np.ndarray] = []
        for t in row:
            parts += [t, np.full((t.shape[0], gap, 3), 255, np.uint8)]
        rows += [
            np.concatenate(parts[:-1], 1),
            np.full((gap, parts[0].shape[1] * columns + gap * (columns - 1), 3), 255, np.uint8),
        ]
    return np.concatenate(rows[:-1], 0)
