"""Multi-scale depth decoder: sigmoid disparity, mapped to metric depth in [min_depth, max_depth].

The layout follows monodepth2's decoder (Godard et al., ICCV 2019): five up-convolution stages with
ELU, nearest-neighbour upsampling and skip connections from the encoder, and a 3x3 "disparity"
convolution + sigmoid at scales 0-3 (strides 1, 2, 4, 8). The sigmoid output ``s`` is mapped linearly
to a disparity in ``[1/max_depth, 1/min_depth]`` (1/m) and depth = 1 / disparity (DESIGN.md section 5).

Initialisation (DESIGN.md section 6b): with metric poses from step 0, monodepth2's default head
(``s = 0.5`` => depth ~0.2 m for 0.1-100 m) collapsed to the maximum depth. The disparity heads are
therefore initialised with small weights and a bias giving ``init_depth`` (10 m) everywhere.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dynadepth_core.nets.errors import NetError


def sigmoid_to_depth(s: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """Sigmoid output (any shape, in [0, 1]) -> metric depth [m] in [min_depth, max_depth]."""
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    return 1.0 / (min_disp + (max_disp - min_disp) * s)


def depth_to_logit(depth_m: float, min_depth: float, max_depth: float) -> float:
    """The pre-sigmoid value whose depth is ``depth_m`` (inverse of :func:`sigmoid_to_depth`)."""
    if not min_depth < depth_m < max_depth:
        raise NetError(f"initial depth {depth_m} m must lie strictly inside [{min_depth}, {max_depth}] m")
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    s = (1.0 / depth_m - min_disp) / (max_disp - min_disp)
    return math.log(s / (1.0 - s))


class ReflectConv2d(nn.Conv2d):
    """3x3 convolution with 1-pixel reflection padding, padded in the input's dtype under autocast.

    CPU autocast lists ``reflection_pad2d`` among its float32 operators: inside a bf16 region a plain
    ``Conv2d(padding_mode="reflect")`` casts its bf16 input up to float32, pads, and the convolution
    casts the padded map back to bf16 (and the backward does both casts again). Padding copies values,
    so padding the bf16 map directly gives the same bf16 input to the convolution, bit for bit, without
    the four full-size casts (issue #17: ~4 % of a bf16 training step, docs/PERFORMANCE.md). Outside
    autocast (float32, or bf16 weights at inference) the path is ``nn.Conv2d``'s own. The parameters,
    the state dict and the module's attributes are those of ``nn.Conv2d(.., 3, padding=1,
    padding_mode="reflect")``.
    """

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__(in_ch, out_ch, 3, padding=1, padding_mode="reflect")

    def _conv_forward(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        if not torch.is_autocast_enabled(x.device.type):
            return super()._conv_forward(x, weight, bias)
        with torch.autocast(device_type=x.device.type, enabled=False):
            x = F.pad(x, (1, 1, 1, 1), mode="reflect")
        return F.conv2d(x, weight, bias, self.stride, 0, self.dilation, self.groups)


class ConvBlock(nn.Module):
    """3x3 reflection-padded convolution followed by ELU."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.conv = ReflectConv2d(in_ch, out_ch)
        self.act = nn.ELU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_ch, H, W) -> (B, out_ch, H, W)."""
        return self.act(self.conv(x))


class DepthDecoder(nn.Module):
    """Encoder features -> sigmoid disparity maps at ``scales`` (0 = input resolution).

    ``num_ch_enc``: channels of the five encoder features (strides 2..32). ``width`` scales the
    decoder channels ``[16, 32, 64, 128, 256]``. Output: ``{s: (B, 1, H / 2^s, W / 2^s)}`` in [0, 1].
    """

    def __init__(
        self,
        num_ch_enc: list[int],
        scales: tuple[int, ...] = (0, 1, 2, 3),
        width: float = 1.0,
        init_depth: float = 10.0,
        min_depth: float = 0.1,
        max_depth: float = 100.0,
    ) -> None:
        super().__init__()
        if len(num_ch_enc) != 5:
            raise NetError(f"depth decoder needs 5 encoder feature maps, got {len(num_ch_enc)}")
        if not scales or any(s not in (0, 1, 2, 3) for s in scales):
            raise NetError(f"depth decoder scales must be a non-empty subset of (0, 1, 2, 3), got {scales}")
        self.scales = tuple(sorted(scales))
        self.num_ch_dec = [max(8, round(c * width)) for c in (16, 32, 64, 128, 256)]
        self.upconv0 = nn.ModuleList()
        self.upconv1 = nn.ModuleList()
        for i in range(4, -1, -1):
            in0 = num_ch_enc[-1] if i == 4 else self.num_ch_dec[i + 1]
            self.upconv0.append(ConvBlock(in0, self.num_ch_dec[i]))
            in1 = self.num_ch_dec[i] + (num_ch_enc[i - 1] if i > 0 else 0)
            self.upconv1.append(ConvBlock(in1, self.num_ch_dec[i]))
        self.dispconvs = nn.ModuleDict(
            {str(s): ReflectConv2d(self.num_ch_dec[s], 1) for s in self.scales}
        )
        bias = depth_to_logit(init_depth, min_depth, max_depth)
        for conv in self.dispconvs.values():
            assert isinstance(conv, nn.Conv2d)
            with torch.no_grad():
                conv.weight.mul_(0.1)  # small weights: the first depth map is ~init_depth everywhere
                assert conv.bias is not None
                conv.bias.fill_(bias)

    def forward(self, features: list[torch.Tensor]) -> dict[int, torch.Tensor]:
        """Five encoder features -> ``{scale: sigmoid disparity (B, 1, H/2^s, W/2^s)}``."""
        x = features[-1]
        out: dict[int, torch.Tensor] = {}
        for j, i in enumerate(range(4, -1, -1)):
            x = self.upconv0[j](x)
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], dim=1)
            x = self.upconv1[j](x)
            if i in self.scales:
                out[i] = torch.sigmoid(self.dispconvs[str(i)](x))
        return out
