"""ResNet encoders: torchvision key names, parameter counts, ImageNet loading, 6-channel conv1."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from dynadepth_core.nets.errors import NetError
from dynadepth_core.nets.resnet import ResNetEncoder, adapt_imagenet_state, load_imagenet_weights


def _count(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def test_resnet18_keys_and_size_match_torchvision() -> None:
    enc = ResNetEncoder(18)
    keys = set(enc.state_dict())
    for k in (
        "conv1.weight",
        "bn1.running_mean",
        "layer1.0.conv1.weight",
        "layer2.0.downsample.0.weight",
        "layer2.0.downsample.1.running_var",
        "layer4.1.bn2.bias",
        "layer3.1.conv2.weight",
    ):
        assert k in keys
    # torchvision resnet18 has 11,689,512 parameters, of which fc has 512 * 1000 + 1000
    assert _count(enc) == 11_689_512 - 513_000
    assert enc.num_ch_enc == [64, 64, 128, 256, 512]


def test_resnet50_keys_and_size_match_torchvision() -> None:
    enc = ResNetEncoder(50)
    assert "layer1.0.conv3.weight" in enc.state_dict() and "layer1.0.downsample.0.weight" in enc.state_dict()
    assert _count(enc) == 25_557_032 - 2_049_000
    assert enc.num_ch_enc == [64, 256, 512, 1024, 2048]


def test_width_multiplier_and_feature_strides() -> None:
    enc = ResNetEncoder(18, width=0.5)
    feats = enc(torch.rand(2, 3, 64, 128))
    assert [f.shape[1] for f in feats] == [32, 32, 64, 128, 256]
    assert [f.shape[-1] for f in feats] == [64, 32, 16, 8, 4]
    with pytest.raises(NetError, match="expects"):
        enc(torch.rand(1, 6, 64, 64))


def test_imagenet_file_loads_and_pose_conv1_is_averaged(tmp_path: Path) -> None:
    torch.manual_seed(0)
    rgb = ResNetEncoder(18).eval()
    state = {**rgb.state_dict(), "fc.weight": torch.zeros(1000, 512), "fc.bias": torch.zeros(1000)}
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    pose = ResNetEncoder(18, num_input_images=2)
    load_imagenet_weights(pose, path)
    pose.eval()
    x = torch.rand(1, 3, 64, 64)
    # two identical images through the averaged 6-channel conv1 == one image through the RGB net
    torch.testing.assert_close(pose(torch.cat([x, x], 1))[-1], rgb(x)[-1], rtol=1e-4, atol=1e-5)
    assert adapt_imagenet_state(state, 2)["conv1.weight"].shape == (64, 6, 7, 7)


def test_imagenet_mismatch_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "r50.pth"
    torch.save(ResNetEncoder(50).state_dict(), path)
    with pytest.raises(NetError, match="does not match a ResNet-18"):
        load_imagenet_weights(ResNetEncoder(18), path)
    with pytest.raises(NetError, match=r"width 1\.0"):
        load_imagenet_weights(ResNetEncoder(18, width=0.5), path)
    with pytest.raises(NetError, match="cannot read"):
        load_imagenet_weights(ResNetEncoder(18), tmp_path / "missing.pth")
