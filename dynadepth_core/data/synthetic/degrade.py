"""Vision degradations for the robustness study (paper Sec. 4.4, Table 4).

* ``illumination``: every image independently gets a random brightness and contrast change with
  factors ``1 + b`` and ``1 + c``, ``b, c ~ U(-0.5, 0.5)`` (the paper: "randomly alternating image
  contrast within a range 0.5"; the factors follow torchvision's ColorJitter convention):
  ``I1 = I (1 + b)``, ``I' = clip((I1 - mean(I1)) (1 + c) + mean(I1))``, drawn per frame, not per
  triplet.
* ``moving-objects``: cars that really drive through the scene (added by the world generator, so
  they are in the GT depth too) *plus* the paper's three black squares per image, 150 x 150 px at
  KITTI's 1242 x 375, scaled to the image size, at random positions drawn per frame. The squares
  are painted on the RGB only; the GT depth stays the scene's.
* ``none``: the clean rendering.

Draws come from ``numpy.random.default_rng([seed, 5150, frame])``: deterministic per seed and frame.
"""

from __future__ import annotations

import numpy as np

from dynadepth_core.data.synthetic.errors import SynthError

DEGRADATIONS = ("none", "illumination", "moving-objects")
KITTI_WIDTH, KITTI_HEIGHT = 1242, 375
SQUARE_PX_AT_KITTI = 150
N_SQUARES = 3
MAX_CHANGE = 0.5


class Degrader:
    """Apply one degradation to float RGB frames ``(H, W, 3)`` in [0, 1] -> uint8."""

    def __init__(self, kind: str, seed: int, width: int, height: int) -> None:
        if kind not in DEGRADATIONS:
            raise SynthError(f"unknown degradation {kind!r}: use one of {', '.join(DEGRADATIONS)}")
        self.kind, self.seed, self.width, self.height = kind, seed, width, height
        # Scale the side with the image size (geometric mean of both axis ratios).
        scale = np.sqrt((width / KITTI_WIDTH) * (height / KITTI_HEIGHT))
        self.square_px = max(1, min(width, height, round(SQUARE_PX_AT_KITTI * scale)))

    def params(self, index: int) -> dict[str, float | list[tuple[int, int]]]:
        """The random draws of frame ``index``: contrast/brightness or square corners (x, y)."""
        rng = np.random.default_rng([self.seed, 5150, index])
        if self.kind == "illumination":
            return {
                "contrast": float(rng.uniform(-MAX_CHANGE, MAX_CHANGE)),
                "brightness": float(rng.uniform(-MAX_CHANGE, MAX_CHANGE)),
            }
        if self.kind == "moving-objects":
            s = self.square_px
            xs = rng.integers(0, self.width - s + 1, N_SQUARES)
            ys = rng.integers(0, self.height - s + 1, N_SQUARES)
            return {"squares": [(int(x), int(y)) for x, y in zip(xs, ys, strict=True)]}
        return {}

    def apply(self, index: int, rgb: np.ndarray) -> np.ndarray:
        """Degraded frame ``index`` as uint8 (H, W, 3)."""
        img = np.asarray(rgb, dtype=np.float32)
        p = self.params(index)
        if self.kind == "illumination":
            c, b = float(p["contrast"]), float(p["brightness"])  # type: ignore[arg-type]
            img = img * (1.0 + b)
            mean = float(img.mean())
            img = (img - mean) * (1.0 + c) + mean
        out = np.clip(np.rint(np.clip(img, 0.0, 1.0) * 255.0), 0, 255).astype(np.uint8)
        if self.kind == "moving-objects":
            s = self.square_px
            for x, y in p["squares"]:  # type: ignore[union-attr]
                out[y : y + s, x : x + s] = 0
        return out
