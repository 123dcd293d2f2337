"""Deterministic vision degradations for the robustness evaluation (paper Sec. 4.4, Table 4).

The paper simulates *illumination change* by randomly altering the image contrast within a range
of 0.5, and *moving objects* by inserting three 150x150 black squares, each image perturbed on
its own. Here:

* ``illumination``: contrast factor ``c ~ U(0.5, 1.5)`` about the image's mean grey level
  (``out = mean + c (img - mean)``, the definition of torchvision's ``adjust_contrast``);
* ``moving-objects``: three black squares of side ``150 * W / 640`` pixels (150 px at the paper's
  640x192 network input, scaled with the image width, capped at the image height), placed
  uniformly inside the image.

The random draw depends only on ``(seed, frame index, kind)``, so a bag evaluates identically on
every run and machine, and the same frames are degraded for DynaDepth and for the baseline.
"""

from __future__ import annotations

import numpy as np

from dynadepth_core.evaluation.errors import EvaluationError

__all__ = ["DEGRADATIONS", "degrade_image"]

DEGRADATIONS: tuple[str, ...] = ("none", "illumination", "moving-objects")
_KIND_ID = {"illumination": 1, "moving-objects": 2}
_PAPER_SQUARE_PX = 150
_PAPER_WIDTH_PX = 640
_SQUARES = 3
_CONTRAST_RANGE = 0.5


def degrade_image(rgb: np.ndarray, kind: str, seed: int, index: int) -> np.ndarray:
    """Degrade one ``(H, W, 3) uint8`` RGB image; returns a new array (the input is untouched).

    kind: ``none``, ``illumination`` or ``moving-objects``; seed, index: the deterministic draw.
    """
    if kind not in DEGRADATIONS:
        raise EvaluationError(f"unknown degradation {kind!r}: use one of {', '.join(DEGRADATIONS)}")
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise EvaluationError(f"degrade_image needs an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
    if kind == "none":
        return img.copy()
    rng = np.random.default_rng([int(seed), int(index), _KIND_ID[kind]])
    if kind == "illumination":
        factor = rng.uniform(1.0 - _CONTRAST_RANGE, 1.0 + _CONTRAST_RANGE)
        grey = img.astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        mean = float(grey.mean())
        out = mean + factor * (img.astype(np.float32) - mean)
        return np.clip(np.rint(out), 0, 255).astype(np.uint8)
    height, width = img.shape[:2]
    side = max(1, min(height, width, round(_PAPER_SQUARE_PX * width / _PAPER_WIDTH_PX)))
    out = img.copy()
    for _ in range(_SQUARES):
        top = int(rng.integers(0, height - side + 1))
        left = int(rng.integers(0, width - side + 1))
        out[top : top + side, left : left + side] = 0
    return out
