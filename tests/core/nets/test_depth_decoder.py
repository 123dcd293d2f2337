"""ReflectConv2d: the depth decoder's reflection-padded convolution pads in the input's dtype under autocast."""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode

from dynadepth_core.nets import build_model, preset_config
from dynadepth_core.nets.depth_decoder import ReflectConv2d


class _PadDtypes(TorchDispatchMode):
    """Records the dtype of every reflection-pad input that reaches the kernels (below autocast)."""

    def __init__(self) -> None:
        super().__init__()
        self.dtypes: list[torch.dtype] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        if func.overloadpacket is torch.ops.aten.reflection_pad2d:
            self.dtypes.append(args[0].dtype)
        return func(*args, **(kwargs or {}))


def _pair() -> tuple[ReflectConv2d, nn.Conv2d]:
    torch.manual_seed(0)
    ours = ReflectConv2d(8, 4)
    plain = nn.Conv2d(8, 4, 3, padding=1, padding_mode="reflect")
    plain.load_state_dict(ours.state_dict())
    return ours, plain


def test_reflect_conv_is_a_reflection_padded_conv2d_outside_autocast() -> None:
    ours, plain = _pair()
    assert list(ours.state_dict()) == list(plain.state_dict())
    assert (ours.padding, ours.padding_mode, ours.kernel_size) == ((1, 1), "reflect", (3, 3))
    x = torch.rand(2, 8, 6, 10)
    assert torch.equal(ours(x), plain(x))


def test_under_bf16_autocast_the_pad_stays_bf16_and_the_output_is_bit_identical() -> None:
    ours, plain = _pair()
    x = torch.rand(2, 8, 6, 10).to(torch.bfloat16)
    xs = [x.clone().requires_grad_(True) for _ in range(2)]
    outs, pads = [], []
    for conv, xi in zip((ours, plain), xs, strict=True):
        with _PadDtypes() as mode, torch.autocast("cpu", dtype=torch.bfloat16):
            y = conv(xi)
        outs.append(y)
        pads.append(mode.dtypes)
    # autocast lists reflection_pad2d as a float32 op on the CPU: nn.Conv2d pads an upcast copy
    assert pads[1] == [torch.float32]
    assert pads[0] == [torch.bfloat16]
    assert outs[0].dtype == outs[1].dtype == torch.bfloat16
    assert torch.equal(outs[0], outs[1])  # padding copies values: the convolution sees the same input
    g = torch.rand_like(outs[0])
    for y in outs:
        y.backward(g)
    assert xs[0].grad is not None and xs[1].grad is not None
    torch.testing.assert_close(xs[0].grad.float(), xs[1].grad.float(), rtol=1e-2, atol=1e-2)
    assert ours.weight.grad is not None and plain.weight.grad is not None
    assert torch.equal(ours.weight.grad, plain.weight.grad)


def test_the_decoders_depth_under_autocast_matches_plain_reflection_convolutions() -> None:
    torch.manual_seed(1)
    model = build_model(preset_config("cpu")).eval()
    plain = copy.deepcopy(model)
    swapped = 0
    for module in plain.depth_decoder.modules():
        if type(module) is ReflectConv2d:
            module.__class__ = nn.Conv2d
            swapped += 1
    assert swapped == 10 + len(model.depth_decoder.scales)  # ten ConvBlocks and the disparity heads
    x = torch.rand(1, 3, 96, 320)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        a = model.predict_depth(x)
        b = plain.predict_depth(x)
    assert torch.equal(a, b)
