"""ResNet-18/50 feature encoders with torchvision's parameter names, written here.

torchvision cannot be installed beside our pinned torch (DESIGN.md section 7), so the residual
encoders of He et al. (CVPR 2016) are re-implemented with the *same state-dict keys* as
``torchvision.models.resnet18/50`` (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer1.0.downsample.0``,
...). A user can therefore load ImageNet weights from a local torchvision state-dict file
(:func:`load_imagenet_weights`); nothing is ever downloaded.

Two additions beside torchvision's layout, both as in monodepth2 (Godard et al., ICCV 2019):

* ``num_input_images``: the pose encoder sees two RGB images stacked on channels (6 channels). Its
  ImageNet ``conv1`` weight is the RGB kernel repeated per image and divided by the number of
  images, so the response to two identical images equals the RGB network's response to one.
* ``width``: a channel multiplier (``0.5`` gives widths 32-256 for ResNet-18), used by the CPU preset.
  ImageNet weights only fit ``width == 1``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from dynadepth_core.nets.errors import NetError

_BLOCKS = {18: ("basic", (2, 2, 2, 2)), 34: ("basic", (3, 4, 6, 3)), 50: ("bottleneck", (3, 4, 6, 3))}


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with an identity (or 1x1 projection) shortcut (ResNet-18/34)."""

    expansion = 1

    def __init__(self, in_ch: int, ch: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, ch, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(ch, ch, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(ch)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_ch != ch:
            self.downsample = nn.Sequential(nn.Conv2d(in_ch, ch, 1, stride, bias=False), nn.BatchNorm2d(ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_ch, H, W) -> (B, ch, H/stride, W/stride)."""
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (strided, as torchvision's "ResNet v1.5"), 1x1 expand x4 (ResNet-50)."""

    expansion = 4

    def __init__(self, in_ch: int, ch: int, stride: int) -> None:
        super().__init__()
        out_ch = ch * self.expansion
        self.conv1 = nn.Conv2d(in_ch, ch, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(ch)
        self.conv2 = nn.Conv2d(ch, ch, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(ch)
        self.conv3 = nn.Conv2d(ch, out_ch, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), nn.BatchNorm2d(out_ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_ch, H, W) -> (B, 4 ch, H/stride, W/stride)."""
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNetEncoder(nn.Module):
    """Multi-scale ResNet features of ``num_input_images`` RGB images stacked on channels.

    Input ``(B, 3 * num_input_images, H, W)`` in [0, 1] (normalised inside with monodepth2's
    ``(x - 0.45) / 0.225``); H and W multiples of 32. Output: five feature maps at strides
    2, 4, 8, 16, 32 with channels :attr:`num_ch_enc`.
    """

    def __init__(self, num_layers: int = 18, num_input_images: int = 1, width: float = 1.0) -> None:
        super().__init__()
        if num_layers not in _BLOCKS:
            raise NetError(f"unsupported ResNet depth {num_layers}; use one of {sorted(_BLOCKS)}")
        if not 0.0 < width <= 4.0:
            raise NetError(f"encoder width multiplier {width} is out of range; use a value in (0, 4], e.g. 0.5 or 1")
        kind, counts = _BLOCKS[num_layers]
        block: type[BasicBlock] | type[Bottleneck] = BasicBlock if kind == "basic" else Bottleneck
        base = [max(8, round(c * width)) for c in (64, 128, 256, 512)]
        stem = max(8, round(64 * width))
        self.num_layers = num_layers
        self.num_input_images = num_input_images
        self.width = width
        self.conv1 = nn.Conv2d(3 * num_input_images, stem, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        in_ch = stem
        layers: list[nn.Sequential] = []
        for i, (ch, n) in enumerate(zip(base, counts)):
            blocks: list[nn.Module] = []
            for j in range(n):
                blocks.append(block(in_ch, ch, 2 if (j == 0 and i > 0) else 1))
                in_ch = ch * block.expansion
            layers.append(nn.Sequential(*blocks))
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        self.num_ch_enc: list[int] = [stem] + [c * block.expansion for c in base]
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(B, 3 n, H, W) in [0, 1] -> features at strides 2..32."""
        if x.dim() != 4 or x.shape[1] != 3 * self.num_input_images:
            raise NetError(f"encoder expects (B, {3 * self.num_input_images}, H, W) images, got {tuple(x.shape)}")
        x = (x - 0.45) / 0.225
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


def adapt_imagenet_state(state: dict[str, torch.Tensor], num_input_images: int) -> dict[str, torch.Tensor]:
    """Drop torchvision's classifier (``fc.*``) and spread ``conv1`` over ``num_input_images``.

    The 6-channel pose encoder gets ``cat([W] * n, dim=1) / n`` (monodepth2's rule), so stacked
    identical images produce the ImageNet response.
    """
    out = {k: v for k, v in state.items() if not k.startswith("fc.")}
    if num_input_images > 1 and "conv1.weight" in out:
        w = out["conv1.weight"]
        out["conv1.weight"] = torch.cat([w] * num_input_images, dim=1) / num_input_images
    return out


def load_imagenet_weights(encoder: ResNetEncoder, path: str | Path) -> None:
    """Load a local torchvision ResNet state dict (``resnet18-*.pth``) into ``encoder``.

    Raises :class:`NetError` if the file is missing/unreadable, the width multiplier is not 1, or
    the keys/shapes do not match (e.g. a ResNet-50 file for a ResNet-18 encoder).
    """
    path = Path(path)
    if encoder.width != 1.0:
        raise NetError(f"ImageNet weights need encoder width 1.0, this encoder has width {encoder.width}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, ValueError) as err:
        raise NetError(f"cannot read ImageNet weights {path}: {err}; pass a torchvision state-dict .pth file") from err
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise NetError(f"{path} does not hold a state dict (got {type(state).__name__})")
    state = adapt_imagenet_state(state, encoder.num_input_images)
    own = encoder.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    bad = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or bad:
        raise NetError(
            f"{path} does not match a ResNet-{encoder.num_layers} encoder: missing {missing[:3]}, "
            f"unexpected {unexpected[:3]}, wrong shape {bad[:3]}; use the torchvision file of the same depth"
        )
    encoder.load_state_dict(state)
