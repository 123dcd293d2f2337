"""The DynaDepth model facade: depth net, pose net with uncertainty, velocity/gravity nets.

``build_model(ModelConfig) -> DynaDepthModel`` (docs/ARCHITECTURE.md). Presets:

* ``cpu``: ResNet-18 at width 0.5 (widths 32-256, ~5 M parameters with the pose net) at 320x96,
  two loss scales, velocity/gravity heads shared with the pose encoder (DESIGN.md section 7: full
  resolution training on 2 cores is too slow);
* ``paper``: ResNet-18 at full width, 640x192, four scales, separate velocity and gravity nets
  (paper Sec. 4.1).

``ModelConfig`` is a plain dataclass of ints/floats/strings so it is stored inside checkpoints as a
dict and loaded with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from dynadepth_core.geometry.warp import rotate_view
from dynadepth_core.nets.depth_decoder import DepthDecoder, sigmoid_to_depth
from dynadepth_core.nets.errors import NetError
from dynadepth_core.nets.pose_net import HEAD_SCALE, PoseNet, PoseOutput, VectorNet
from dynadepth_core.nets.resnet import ResNetEncoder

DEPTH_SCALE_RANGE = (0.2, 5.0)
"""The calibrated depth levels a :class:`ModelConfig` accepts (``depth_scale``)."""


@dataclass
class ModelConfig:
    """Network architecture and input resolution (everything needed to rebuild the weights' model).

    height, width: network input size [px], multiples of 32. min_depth/max_depth [m]: the
    disparity range. init_depth [m]: the first depth output. vg_net: ``separate`` (paper),
    ``shared`` (heads on the pose encoder) or ``none`` (v and g come from elsewhere).
    velocity_scale / gravity_scale: multiply the 0.01-scaled v / g heads (so O(1) raw outputs
    mean O(1) m/s and m/s^2). gravity_prior_c: gravity (pointing up) in the camera frame that the
    gravity head predicts a residual on. rot_var_center [rad^2], trans_var_center [m^2],
    var_log10_range: the pose-net covariance bounds (see ``nets.pose_net``). pose_trans_gain:
    multiplies the 0.01-scaled translation head (1 = the original; see ``nets.pose_net``).
    pose_cov_scale: per-axis factors [rx, ry, rz, tx, ty, tz] on the pose net's variances, fitted
    after training from sensors only (``training.calibration``); ones = uncalibrated.
    depth_scale: the depth net's level, fitted after training from sensors only
    (:func:`dynadepth_core.training.calibration.fit_depth_scale`: the tracks' steps lifted with this depth
    against the IMU propagated from the GNSS speed): metric depth is the network's times this; 1 =
    uncalibrated. A trained net's level lands a few percent off from run to run (the photometric losses
    cannot see it, the IMU's share of it is small on a car), and a car's camera + IMU odometry takes it whole.
    pose_derotate: the pose net sees its second image turned into the first's orientation by the
    gyro's rotation over the interval (:meth:`DynaDepthModel.pose_pair`), so the pair differs only by
    the translation it is asked for; every caller then passes the gyro rotation and ``K``.
    focal_ref_over_width: 0 = the depth net's output is metric depth (the original). > 0 = a
    focal-normalised depth net (:meth:`DynaDepthModel.focal_factor`): it predicts the depth of a
    canonical camera whose ``fx / W`` is this value, and metric depth is that times
    ``(fx / W) / focal_ref_over_width`` of the actual camera, so one model serves lenses of different
    fields of view (CAM-Convs, Facil et al., CVPR 2019; Metric3D's canonical camera, Yin et al., ICCV
    2023). Every depth caller then passes ``K``.
    """

    encoder_layers: int = 18
    encoder_width: float = 1.0
    pose_encoder_layers: int = 18
    pose_encoder_width: float = 1.0
    decoder_width: float = 1.0
    height: int = 192
    width: int = 640
    scales: tuple[int, ...] = (0, 1, 2, 3)
    min_depth: float = 0.1
    max_depth: float = 100.0
    init_depth: float = 10.0
    pose_input_scale: float = 1.0
    vg_net: str = "separate"
    velocity_scale: float = 100.0
    gravity_scale: float = 100.0
    gravity_prior_c: tuple[float, float, float] = (0.0, -9.80665, 0.0)
    rot_var_center: float = 1e-4
    trans_var_center: float = 1e-2
    var_log10_range: float = 2.0
    pose_trans_gain: float = 1.0
    pose_cov_scale: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    pose_derotate: bool = False
    focal_ref_over_width: float = 0.0
    depth_scale: float = 1.0

    def validate(self) -> None:
        """Raise :class:`NetError` naming the first invalid field."""
        if self.height % 32 or self.width % 32 or self.height <= 0 or self.width <= 0:
            raise NetError(f"model input {self.width}x{self.height} must be positive multiples of 32 (e.g. 320x96)")
        if self.height < 64 or self.width < 64:
            # The encoder downsamples by 32; a 1-pixel deepest map breaks the decoder's reflection padding.
            raise NetError(f"model input {self.width}x{self.height} is too small: height and width must be >= 64")
        if self.vg_net not in ("separate", "shared", "none"):
            raise NetError(f"vg_net must be 'separate', 'shared' or 'none', got {self.vg_net!r}")
        if not 0 < self.min_depth < self.init_depth < self.max_depth:
            raise NetError(
                f"need 0 < min_depth < init_depth < max_depth, got {self.min_depth}, {self.init_depth}, "
                f"{self.max_depth}"
            )
        if not 0.0 < self.pose_input_scale <= 1.0:
            raise NetError(f"pose_input_scale must be in (0, 1], got {self.pose_input_scale}")
        if self.rot_var_center <= 0 or self.trans_var_center <= 0 or self.var_log10_range <= 0:
            raise NetError("rot_var_center, trans_var_center and var_log10_range must be positive")
        if not (self.focal_ref_over_width == 0.0 or 0.05 <= self.focal_ref_over_width <= 20.0):
            raise NetError(f"focal_ref_over_width must be 0 (off) or a canonical fx/W in [0.05, 20] (e.g. 0.58, "
                           f"KITTI's), got {self.focal_ref_over_width}")
        if len(self.pose_cov_scale) != 6 or not all(0 < float(x) < float("inf") for x in self.pose_cov_scale):
            raise NetError(f"pose_cov_scale must be 6 positive finite factors, got {list(self.pose_cov_scale)}")
        if not DEPTH_SCALE_RANGE[0] <= float(self.depth_scale) <= DEPTH_SCALE_RANGE[1]:
            raise NetError(f"depth_scale must be a factor in {list(DEPTH_SCALE_RANGE)} (1 = uncalibrated), got "
                           f"{self.depth_scale}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists instead of tuples) for YAML, JSON and checkpoints."""
        d = dataclasses.asdict(self)
        d["scales"] = list(self.scales)
        d["gravity_prior_c"] = list(self.gravity_prior_c)
        d["pose_cov_scale"] = [float(x) for x in self.pose_cov_scale]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`NetError` naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise NetError(f"unknown model config key(s) {unknown}; known keys: {sorted(names)}")
        kw = dict(d)
        if "scales" in kw:
            kw["scales"] = tuple(int(s) for s in kw["scales"])
        if "gravity_prior_c" in kw:
            kw["gravity_prior_c"] = tuple(float(x) for x in kw["gravity_prior_c"])
        if "pose_cov_scale" in kw:
            kw["pose_cov_scale"] = tuple(float(x) for x in kw["pose_cov_scale"])
        cfg = cls(**kw)
        cfg.validate()
        return cfg


PRESETS: dict[str, dict[str, Any]] = {
    "cpu": dict(
        encoder_width=0.5,
        pose_encoder_width=0.5,
        decoder_width=1.0,
        height=96,
        width=320,
        scales=(0, 1),
        vg_net="shared",
        pose_input_scale=1.0,
    ),
    "paper": dict(
        encoder_width=1.0, pose_encoder_width=1.0, height=192, width=640, scales=(0, 1, 2, 3), vg_net="separate"
    ),
}


def preset_config(name: str, **overrides: Any) -> ModelConfig:
    """A :class:`ModelConfig` from a preset name (``cpu`` or ``paper``) plus overrides."""
    if name not in PRESETS:
        raise NetError(f"unknown model preset {name!r}; use one of {sorted(PRESETS)}")
    d = {**PRESETS[name], **overrides}
    return ModelConfig.from_dict({k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()})


class DynaDepthModel(nn.Module):
    """Depth net M_d, pose net M_p (with covariance) and velocity/gravity nets M_v, M_g."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.depth_encoder = ResNetEncoder(cfg.encoder_layers, 1, cfg.encoder_width)
        self.depth_decoder = DepthDecoder(
            self.depth_encoder.num_ch_enc, cfg.scales, cfg.decoder_width, cfg.init_depth, cfg.min_depth, cfg.max_depth
        )
        self.pose_net = PoseNet(
            cfg.pose_encoder_layers,
            cfg.pose_encoder_width,
            cfg.rot_var_center,
            cfg.trans_var_center,
            cfg.var_log10_range,
            shared_vg=cfg.vg_net == "shared",
            trans_gain=cfg.pose_trans_gain,
            cov_scale=cfg.pose_cov_scale,
        )
        self.velocity_net = (
            VectorNet(cfg.pose_encoder_layers, cfg.pose_encoder_width) if cfg.vg_net == "separate" else None
        )
        self.gravity_net = (
            VectorNet(cfg.pose_encoder_layers, cfg.pose_encoder_width) if cfg.vg_net == "separate" else None
        )
        self.register_buffer(
            "gravity_prior_c", torch.tensor(cfg.gravity_prior_c, dtype=torch.float32), persistent=False
        )

    @property
    def input_size(self) -> tuple[int, int]:
        """(height, width) the networks were built and trained for [px]."""
        return self.cfg.height, self.cfg.width

    def _check_images(self, img: torch.Tensor, name: str) -> None:
        if img.dim() != 4 or img.shape[1] != 3:
            raise NetError(f"{name} must be (B, 3, H, W) RGB in [0, 1], got {tuple(img.shape)}")

    def _to_input_size(self, img: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
        h, w = self.input_size
        h, w = max(32, round(h * scale / 32) * 32), max(32, round(w * scale / 32) * 32)
        if img.shape[-2:] == (h, w):
            return img
        return F.interpolate(img, size=(h, w), mode="bilinear", align_corners=False)

    def depth_net(self, img: torch.Tensor) -> dict[int, torch.Tensor]:
        """(B,3,H,W) at the model's input size -> ``{scale: sigmoid disparity (B,1,H/2^s,W/2^s)}``."""
        self._check_images(img, "depth-net input")
        return self.depth_decoder(self.depth_encoder(img))

    @property
    def focal_normalised(self) -> bool:
        """True when depth needs the camera's ``K`` (``cfg.focal_ref_over_width > 0``)."""
        return self.cfg.focal_ref_over_width > 0.0

    def focal_factor(self, K: torch.Tensor | None, width: int) -> torch.Tensor | None:
        """Canonical -> metric depth multiplier ``(fx / width) / focal_ref_over_width`` as (B, 1, 1, 1), or
        None for a model without focal normalisation. ``K`` (B, 3, 3) or (3, 3): intrinsics of an image
        ``width`` pixels wide (any resolution: ``fx / W`` does not change with resizing). Raises
        :class:`NetError` when a focal-normalised model gets no ``K``."""
        if not self.focal_normalised:
            return None
        if K is None:
            raise NetError("this model's depth is focal-normalised (focal_ref_over_width "
                           f"{self.cfg.focal_ref_over_width}): pass the camera intrinsics K of the image")
        fx = K.reshape(-1, 3, 3)[:, 0, 0].float()
        if not bool(torch.isfinite(fx).all()) or bool((fx <= 0).any()):
            raise NetError(f"intrinsics K must have a positive finite fx, got {fx.tolist()}")
        return (fx / (float(width) * self.cfg.focal_ref_over_width))[:, None, None, None]

    def disp_to_depth(self, sigmoid_disp: torch.Tensor, focal: torch.Tensor | None = None) -> torch.Tensor:
        """Sigmoid disparity -> metric depth [m] in [min_depth, max_depth] (times ``focal``, the
        :meth:`focal_factor` of a focal-normalised model: the range is then the canonical camera's), times
        the calibrated level ``depth_scale``."""
        depth = sigmoid_to_depth(sigmoid_disp, self.cfg.min_depth, self.cfg.max_depth)
        if self.cfg.depth_scale != 1.0:
            depth = depth * self.cfg.depth_scale
        return depth if focal is None else depth * focal.to(depth)

    def predict_depth(self, img: torch.Tensor, K: torch.Tensor | None = None) -> torch.Tensor:
        """(B,3,H,W) RGB in [0,1], any size -> metric depth (B,1,H,W) [m].

        Images of another size are resized to :attr:`input_size` for the network and the depth
        is resized back (depth is per pixel, so no intrinsics change is needed). ``K`` (B or 1, 3, 3):
        the intrinsics of ``img`` at its size; required by a focal-normalised model
        (:meth:`focal_factor`), ignored otherwise.
        """
        focal = self.focal_factor(K, img.shape[-1])
        depth = self.predict_canonical_depth(img)
        return depth if focal is None else depth * focal.to(depth)

    def predict_canonical_depth(self, img: torch.Tensor) -> torch.Tensor:
        """:meth:`predict_depth` before the focal factor: the canonical camera's depth of a
        focal-normalised model (metric depth of any other). The runtime applies the factor itself."""
        self._check_images(img, "image")
        h, w = img.shape[-2:]
        s = self.depth_net(self._to_input_size(img))[min(self.cfg.scales)].float()
        depth = self.disp_to_depth(s)
        if depth.shape[-2:] != (h, w):
            depth = F.interpolate(depth, size=(h, w), mode="bilinear", align_corners=False)
        return depth

    def pose_with_vg(self, img_a: torch.Tensor, img_b: torch.Tensor) -> tuple[PoseOutput, torch.Tensor | None]:
        """Pose of the pair plus the shared v/g head's raw output (B, 6) (None unless ``shared``)."""
        self._check_images(img_a, "pose input a")
        a = self._to_input_size(img_a, self.cfg.pose_input_scale)
        b = self._to_input_size(img_b, self.cfg.pose_input_scale)
        return self.pose_net(a, b)

    def pose_pair(
        self, img_a: torch.Tensor, img_b: torch.Tensor, K: torch.Tensor | None = None, R_ab: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The pose net's input pair for ``pose_with_vg``: with ``cfg.pose_derotate``, ``img_b`` turned into
        ``img_a``'s orientation by ``R_ab = R_{c_a c_b} (B, 3, 3)`` (the gyro's, camera axes) through
        ``K (B, 3, 3)`` at the images' size (:func:`~dynadepth_core.geometry.warp.rotate_view`); otherwise
        the images unchanged. Raises :class:`NetError` when a derotating model gets no rotation."""
        if not self.cfg.pose_derotate:
            return img_a, img_b
        if K is None or R_ab is None:
            raise NetError("this model's pose net takes gyro-derotated pairs (pose_derotate): pass the gyro's "
                           "rotation R_ab and the intrinsics K of the images")
        with torch.no_grad():
            return img_a, rotate_view(img_b, K.to(img_b.device), R_ab.to(img_b.device).transpose(-1, -2))

    def pose(self, img_a: torch.Tensor, img_b: torch.Tensor) -> PoseOutput:
        """Pose-net estimate of ``T_a_b`` (points of b into a): ``pose(img_k, img_k1)`` ~ ``T_ck_ck1``."""
        return self.pose_with_vg(img_a, img_b)[0]

    def vg_from_raw(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw 0.01-scaled head outputs (B, 6) [v | g] -> (v (B,3) m/s, g (B,3) m/s^2) in c_a."""
        v = raw[:, :3] * self.cfg.velocity_scale
        prior = self.gravity_prior_c
        assert isinstance(prior, torch.Tensor)
        g = prior.to(raw) + raw[:, 3:] * self.cfg.gravity_scale
        return v, g

    def velocity_gravity(
        self, img_a: torch.Tensor, img_b: torch.Tensor, shared_raw: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Velocity [m/s] and gravity [m/s^2, up] of the IMU in ``c_a`` from the pair (a, b), (B, 3) each.

        With ``vg_net == 'shared'``, pass ``shared_raw`` from :meth:`pose_with_vg` to avoid a second
        pose-encoder pass. Raises :class:`NetError` if the model has no velocity/gravity nets.
        """
        if self.cfg.vg_net == "none":
            raise NetError("this model was built with vg_net='none': v and g come from the data (GNSS, alignment)")
        if self.cfg.vg_net == "shared":
            if shared_raw is None:
                shared_raw = self.pose_with_vg(img_a, img_b)[1]
            assert shared_raw is not None
            return self.vg_from_raw(shared_raw)
        assert self.velocity_net is not None and self.gravity_net is not None
        a = self._to_input_size(img_a, self.cfg.pose_input_scale)
        b = self._to_input_size(img_b, self.cfg.pose_input_scale)
        raw = torch.cat([self.velocity_net(a, b), self.gravity_net(a, b)], dim=1)
        return self.vg_from_raw(raw)


def build_model(cfg: ModelConfig) -> DynaDepthModel:
    """Construct the model of ``cfg`` (randomly initialised; depth head at ``cfg.init_depth``)."""
    return DynaDepthModel(cfg)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


__all__ = ["HEAD_SCALE", "PRESETS", "DynaDepthModel", "ModelConfig", "PoseOutput", "build_model", "preset_config"]
