"""The camera model of the randomized worlds: rendered radiance -> a realistic 8-bit image.

Applied in this order to the float RGB of :class:`~.renderer.Renderer` (``ImageParams`` from
:mod:`.randomize`, fixed per drive except the noise, which is drawn per frame):

1. exposure and white balance: ``I * exposure * wb_gains`` (per drive, so brightness constancy
   between the frames of a drive holds);
2. vignetting: ``I * (1 - v r^2)``, ``r`` the distance from the image centre normalised to 1 at
   the corner (fixed in the image: moves with the camera, a small violation of brightness constancy
   like real lenses);
3. defocus/motion-free blur: a separable Gaussian, sigma ``blur_sigma_px * W / 640`` pixels;
4. sensor noise: ``N(0, shot * I + read^2)`` per pixel and channel, from
   ``numpy.random.default_rng([seed, 8086, frame])``;
5. 8-bit quantisation and, when ``jpeg_quality > 0``, a JPEG-like round trip: YCbCr, 4:2:0 chroma
   subsampling, 8 x 8 DCT with the IJG quality-scaled quantisation tables (Annex K of ITU T.81).
"""

from __future__ import annotations

import numpy as np

from dynadepth_core.data.synthetic.randomize import ImageParams

_Q_LUMA = np.array(
    [
        [16, 11, 10, 16, 24, 40, 51, 61],
        [12, 12, 14, 19, 26, 58, 60, 55],
        [14, 13, 16, 24, 40, 57, 69, 56],
        [14, 17, 22, 29, 51, 87, 80, 62],
        [18, 22, 37, 56, 68, 109, 103, 77],
        [24, 35, 55, 64, 81, 104, 113, 92],
        [49, 64, 78, 87, 103, 121, 120, 101],
        [72, 92, 95, 98, 112, 100, 103, 99],
    ],
    dtype=np.float64,
)
_Q_CHROMA = np.full((8, 8), 99.0)
_Q_CHROMA[:4, :4] = [[17, 18, 24, 47], [18, 21, 26, 66], [24, 26, 56, 99], [47, 66, 99, 99]]


def _dct_matrix() -> np.ndarray:
    k = np.arange(8)
    m = np.cos((2 * k[None, :] + 1) * k[:, None] * np.pi / 16) * np.sqrt(2 / 8)
    m[0] /= np.sqrt(2)
    return m


_D = _dct_matrix()


def _quant_table(base: np.ndarray, quality: int) -> np.ndarray:
    q = max(1, min(100, quality))
    scale = 5000 / q if q < 50 else 200 - 2 * q
    return np.clip(np.floor((base * scale + 50) / 100), 1, 255)


def _blocks_roundtrip(ch: np.ndarray, table: np.ndarray) -> np.ndarray:
    """DCT-quantise-inverse of one channel (H, W) float (level-shifted), H and W multiples of 8."""
    H, W = ch.shape
    b = ch.reshape(H // 8, 8, W // 8, 8).transpose(0, 2, 1, 3)
    coef = _D @ b @ _D.T
    coef = np.round(coef / table) * table
    out = _D.T @ coef @ _D
    return out.transpose(0, 2, 1, 3).reshape(H, W)


def jpeg_roundtrip(rgb8: np.ndarray, quality: int) -> np.ndarray:
    """JPEG-like compression artefacts on uint8 RGB (H, W, 3) -> uint8 (H, W, 3)."""
    H, W, _ = rgb8.shape
    Hp, Wp = -(-H // 16) * 16, -(-W // 16) * 16
    img = np.pad(rgb8.astype(np.float64), ((0, Hp - H), (0, Wp - W), (0, 0)), mode="edge")
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    y = 0.299 * r + 0.587 * g + 0.114 * b
    cb = -0.168736 * r - 0.331264 * g + 0.5 * b
    cr = 0.5 * r - 0.418688 * g - 0.081312 * b
    ql, qc = _quant_table(_Q_LUMA, quality), _quant_table(_Q_CHROMA, quality)
    y = _blocks_roundtrip(y - 128.0, ql) + 128.0
    sub = []
    for c in (cb, cr):
        c2 = c.reshape(Hp // 2, 2, Wp // 2, 2).mean((1, 3))
        c2 = _blocks_roundtrip(c2, qc)
        sub.append(np.repeat(np.repeat(c2, 2, 0), 2, 1))
    cb, cr = sub
    out = np.stack((y + 1.402 * cr, y - 0.344136 * cb - 0.714136 * cr, y + 1.772 * cb), -1)[:H, :W]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _gauss_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    r = max(1, int(np.ceil(3 * sigma)))
    x = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k /= k.sum()
    pad = np.pad(img, ((r, r), (r, r), (0, 0)), mode="edge")
    H, W = img.shape[:2]
    tmp = sum(k[i] * pad[:, i : i + W] for i in range(2 * r + 1))
    return sum(k[i] * tmp[i : i + H] for i in range(2 * r + 1))


class SensorModel:
    """Apply the :class:`ImageParams` of a drive to float RGB frames (H, W, 3) in [0, 1]."""

    def __init__(self, params: ImageParams, seed: int, width: int, height: int) -> None:
        self.p, self.seed = params, seed
        u = (np.arange(width) - (width - 1) / 2) / ((width - 1) / 2)
        v = (np.arange(height) - (height - 1) / 2) / ((height - 1) / 2) * (height / width)
        r2 = (u[None, :] ** 2 + v[:, None] ** 2) / (1 + (height / width) ** 2)
        gain = np.asarray(params.wb_gains) * params.exposure
        self.gain = ((1.0 - params.vignetting * r2)[..., None] * gain).astype(np.float32)
        self.sigma = params.blur_sigma_px * width / 640.0

    def apply(self, index: int, rgb: np.ndarray) -> np.ndarray:
        """The frame as the camera records it: float32 (H, W, 3) in [0, 1], 8-bit levels."""
        img = np.asarray(rgb, dtype=np.float32) * self.gain
        if self.sigma > 0.15:
            img = _gauss_blur(img, self.sigma).astype(np.float32)
        rng = np.random.default_rng([self.seed, 8086, index])
        std = np.sqrt(self.p.noise_shot * np.clip(img, 0, None) + self.p.noise_read**2)
        img = img + std * rng.standard_normal(img.shape).astype(np.float32)
        img8 = np.clip(np.rint(np.clip(img, 0.0, 1.0) * 255.0), 0, 255).astype(np.uint8)
        if self.p.jpeg_quality > 0:
            img8 = jpeg_roundtrip(img8, self.p.jpeg_quality)
        return img8.astype(np.float32) / 255.0
