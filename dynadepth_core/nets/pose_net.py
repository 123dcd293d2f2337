"""Pose network with learned ego-motion uncertainty, and the velocity / gravity networks.

Pose net (paper Sec. 4.1: monodepth2's pose net with 12 instead of 6 outputs): a ResNet encoder on
two RGB images stacked on channels, a decoder of a 1x1 "squeeze" convolution and three 3x3
convolutions averaged over the image, every output multiplied by 0.01 (as the original) so the first
motion estimates are near identity. Outputs, for ``pose(img_a, img_b)`` -> ``T_a_b`` (points of b
into a, so ``pose(img_k, img_k1)`` estimates ``T_ck_ck1``):

* ``phi`` (B, 3) axis-angle [rad], ``trans`` (B, 3) [m];
* six bounded log-variances ``x`` -> diagonal covariance ``cov`` (B, 6, 6), order [rot, trans].

Covariance mapping. The original maps ``x`` to ``c * 10^(3 tanh x)`` with ``c = 10`` (variances in
[1e-2, 1e4]) in its own, virtual-baseline units. We work in rad and m for consecutive frames at
~10 Hz, where a car moves ~1 m and turns ~0.01-0.1 rad, so we centre and bound each block separately:

    var_rot   = rot_var_center   * 10^(var_log10_range * tanh x)   default 1e-4 rad^2 * 10^(+-2)
    var_trans = trans_var_center * 10^(var_log10_range * tanh x)   default 1e-2 m^2   * 10^(+-2)

i.e. rotation std 1 mrad - 0.1 rad and translation std 1 cm - 1 m, starting (x = 0) at 10 mrad and
10 cm. The bounds keep the EKF's innovation covariance well conditioned whatever the net outputs.

Translation gain (``trans_gain``, ``ModelConfig.pose_trans_gain``): the original's 0.01 head scale
acted on translations in its virtual-baseline units (metres / 5.4, ~0.2 per KITTI frame); in metres
(~1 m per frame) the same head needs 5x larger raw outputs and learns the metric translation
correspondingly slower. ``trans_gain`` multiplies the 0.01-scaled translation (1 = the original).

Velocity and gravity nets (paper Sec. 3.1, 4.1): same structure as the pose net with 3 outputs each,
``velocity_gravity(img_a, img_b)`` -> ``v`` [m/s] and ``g`` [m/s^2, pointing up] in ``c_a``. The
cheaper ``shared`` variant puts both 3-output heads on the pose encoder's features. Gravity is
predicted as a residual on a prior direction (``gravity_prior_c``, camera y-down => ``[0, -9.81, 0]``
for a level camera): with heads scaled by 0.01, a plain head would start at g = 0, which makes the
IMU motion of Eq. (5) wrong by ~0.05 m per 0.1 s interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dynadepth_core.nets.errors import NetError
from dynadepth_core.nets.resnet import ResNetEncoder

HEAD_SCALE = 0.01
"""Every net head is multiplied by this at the output (as the original implementation)."""


@dataclass
class PoseOutput:
    """Pose-net estimate of ``T_a_b``: ``phi`` (B, 3) rad, ``trans`` (B, 3) m, ``cov`` (B, 6, 6) [rot, trans]."""

    phi: torch.Tensor
    trans: torch.Tensor
    cov: torch.Tensor


class RegressionDecoder(nn.Module):
    """Encoder's last feature map -> ``num_outputs`` numbers (monodepth2 pose-decoder layout)."""

    def __init__(self, in_ch: int, num_outputs: int, hidden: int = 256) -> None:
        super().__init__()
        self.squeeze = nn.Conv2d(in_ch, hidden, 1)
        self.conv0 = nn.Conv2d(hidden, hidden, 3, padding=1)
        self.conv1 = nn.Conv2d(hidden, hidden, 3, padding=1)
        self.conv2 = nn.Conv2d(hidden, num_outputs, 1)
        self.relu = nn.ReLU(inplace=True)
        self.num_outputs = num_outputs

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """(B, in_ch, h, w) -> (B, num_outputs), already scaled by :data:`HEAD_SCALE`."""
        x = self.relu(self.squeeze(feat))
        x = self.relu(self.conv0(x))
        x = self.relu(self.conv1(x))
        x = self.conv2(x)
        return HEAD_SCALE * x.mean(dim=(2, 3))


def bounded_variance(x: torch.Tensor, center: float, log10_range: float) -> torch.Tensor:
    """``center * 10^(log10_range * tanh(x))``: any real ``x`` -> a variance in
    ``[center * 10^-range, center * 10^range]`` (the original's bounded mapping, re-centred)."""
    return center * torch.pow(10.0, log10_range * torch.tanh(x))


def _pair(img_a: torch.Tensor, img_b: torch.Tensor) -> torch.Tensor:
    if img_a.shape != img_b.shape or img_a.dim() != 4 or img_a.shape[1] != 3:
        raise NetError(
            f"image pair must be two (B, 3, H, W) tensors of equal shape, got {tuple(img_a.shape)} and "
            f"{tuple(img_b.shape)}"
        )
    return torch.cat([img_a, img_b], dim=1)


class PoseNet(nn.Module):
    """Image pair (a, b) -> :class:`PoseOutput` for ``T_a_b`` (and, ``shared``, v/g features)."""

    def __init__(
        self,
        num_layers: int = 18,
        width: float = 1.0,
        rot_var_center: float = 1e-4,
        trans_var_center: float = 1e-2,
        var_log10_range: float = 2.0,
        shared_vg: bool = False,
        trans_gain: float = 1.0,
        cov_scale: tuple[float, ...] = (1.0,) * 6,
    ) -> None:
        super().__init__()
        self.trans_gain = trans_gain
        # post-hoc per-axis variance calibration (training.calibration); not a learned parameter and not
        # in the state dict: it travels in the model config
        self.register_buffer("cov_scale", torch.tensor(cov_scale, dtype=torch.float32), persistent=False)
        self.encoder = ResNetEncoder(num_layers, num_input_images=2, width=width)
        hidden = max(32, round(256 * width))
        self.decoder = RegressionDecoder(self.encoder.num_ch_enc[-1], 12, hidden)
        self.vg_decoder = RegressionDecoder(self.encoder.num_ch_enc[-1], 6, hidden) if shared_vg else None
        self.rot_var_center = rot_var_center
        self.trans_var_center = trans_var_center
        self.var_log10_range = var_log10_range
        self._last_feat: torch.Tensor | None = None

    @torch.no_grad()
    def init_translation(self, trans: torch.Tensor) -> None:
        """Set the translation head's bias so the first outputs are ``trans`` (3,) [m] for every pair
        (the weights stay random): the pose net then starts at the expected step length instead of
        ~0 and does not spend its first hundreds of steps growing to the metric scale."""
        bias = self.decoder.conv2.bias
        assert bias is not None
        bias[3:6] = trans.to(bias) / (HEAD_SCALE * self.trans_gain)

    def _cov_scale(self) -> torch.Tensor:
        scale = self.cov_scale
        assert isinstance(scale, torch.Tensor)
        return scale

    def forward(self, img_a: torch.Tensor, img_b: torch.Tensor) -> tuple[PoseOutput, torch.Tensor | None]:
        """(B,3,H,W) x2 -> (PoseOutput, raw v/g outputs (B, 6) of the shared head or None)."""
        feat = self.encoder(_pair(img_a, img_b))[-1]
        out = self.decoder(feat).float()
        var = torch.cat(
            [
                bounded_variance(out[:, 6:9], self.rot_var_center, self.var_log10_range),
                bounded_variance(out[:, 9:12], self.trans_var_center, self.var_log10_range),
            ],
            dim=1,
        ) * self._cov_scale()
        vg = self.vg_decoder(feat).float() if self.vg_decoder is not None else None
        trans = out[:, 3:6] * self.trans_gain if self.trans_gain != 1.0 else out[:, 3:6]
        return PoseOutput(phi=out[:, :3], trans=trans, cov=torch.diag_embed(var)), vg


class VectorNet(nn.Module):
    """The paper's separate velocity or gravity net: pose-net structure with 3 outputs."""

    def __init__(self, num_layers: int = 18, width: float = 1.0) -> None:
        super().__init__()
        self.encoder = ResNetEncoder(num_layers, num_input_images=2, width=width)
        self.decoder = RegressionDecoder(self.encoder.num_ch_enc[-1], 3, max(32, round(256 * width)))

    def forward(self, img_a: torch.Tensor, img_b: torch.Tensor) -> torch.Tensor:
        """(B,3,H,W) x2 -> (B, 3) (scaled by :data:`HEAD_SCALE`)."""
        return self.decoder(self.encoder(_pair(img_a, img_b))[-1]).float()
