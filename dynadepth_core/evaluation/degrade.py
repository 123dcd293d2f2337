"""Deterministic vision degradations applied on the fly by ``dynadepth eval --degrade`` (paper Table 4).

This reuses the synthetic world's definition (:class:`dynadepth_core.data.synthetic.degrade.Degrader`)
so evaluation-time and training-time degradations are the same thing:

* ``illumination``: per image, brightness and contrast factors ``1 + b``, ``1 + c`` with
  ``b, c ~ U(-0.5, 0.5)`` (the paper: "randomly alternating image contrast within a range 0.5");
* ``moving-objects``: the paper's three black squares, 150 px at KITTI's 1242x375 scaled with the
  image size, at random positions per image (on a recorded bag there are no synthetic cars to add,
  so only the squares apply).

The draw depends only on ``(seed, frame index)``: a bag evaluates identically on every run, and
DynaDepth and the baseline see the same degraded frames. Each image is perturbed on its own, not per
triplet (paper Sec. 4.4).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from dynadepth_core.data.synthetic.degrade import DEGRADATIONS as _SYNTH_DEGRADATIONS
from dynadepth_core.data.synthetic.degrade import Degrader
from dynadepth_core.evaluation.errors import EvaluationError

__all__ = ["DEGRADATIONS", "degrade_image"]

DEGRADATIONS: tuple[str, ...] = tuple(_SYNTH_DEGRADATIONS)


@lru_cache(maxsize=8)
def _degrader(kind: str, seed: int, width: int, height: int) -> Degrader:
    return Degrader(kind, seed, width, height)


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
    height, width = img.shape[:2]
    return _degrader(kind, int(seed), width, height).apply(int(index), img.astype(np.float32) / 255.0)
