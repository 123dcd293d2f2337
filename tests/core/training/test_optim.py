"""DenseFusedAdam: torch's fused Adam, bit for bit, without copying channels_last parameters."""

from __future__ import annotations

import copy

import torch
from torch.profiler import ProfilerActivity, profile

from dynadepth_core.training.optim import DenseFusedAdam


def _params() -> list[torch.nn.Parameter]:
    torch.manual_seed(0)
    cl = [torch.nn.Parameter(torch.randn(8, 4, 3, 3).contiguous(memory_format=torch.channels_last)) for _ in range(3)]
    return [*cl, torch.nn.Parameter(torch.randn(8, 4, 3, 3)), torch.nn.Parameter(torch.randn(8))]


def _grads(params: list[torch.nn.Parameter], step: int, odd_layout: bool) -> None:
    g = torch.Generator().manual_seed(step)
    for i, p in enumerate(params):
        grad = torch.randn(p.shape, generator=g)
        if p.dim() == 4 and p.is_contiguous(memory_format=torch.channels_last) and not (odd_layout and i == 0):
            grad = grad.contiguous(memory_format=torch.channels_last)
        p.grad = grad  # param 0 with odd_layout: a row-major gradient of a channels_last weight (the fallback)


def test_the_same_updates_and_state_as_torch_fused_adam() -> None:
    """Bit for bit torch's fused Adam given gradients in their parameters' layouts; a gradient in another layout is
    applied as that (torch's own fused CPU step walks memory and would put it on the wrong elements)."""
    for odd_layout in (False, True):
        ref_p, ours_p = _params(), _params()
        ref = torch.optim.Adam(ref_p, lr=1e-2, weight_decay=1e-3, fused=True)
        ours = DenseFusedAdam(ours_p, lr=1e-2, weight_decay=1e-3)
        for step in range(4):
            _grads(ref_p, step, False)
            _grads(ours_p, step, odd_layout)
            ref.step()
            ours.step()
        for a, b in zip(ref_p, ours_p, strict=True):
            assert torch.equal(a, b) and a.stride() == b.stride()
            for key in ("step", "exp_avg", "exp_avg_sq"):
                assert torch.equal(ref.state[a][key], ours.state[b][key])
        assert float(ours_p[0].detach().sub(_params()[0].detach()).abs().max()) > 1e-3  # it did move
        eager_p = _params()  # and the non-fused Adam agrees to rounding, whatever the gradient's layout
        eager = torch.optim.Adam(eager_p, lr=1e-2, weight_decay=1e-3, foreach=False)
        for step in range(4):
            _grads(eager_p, step, odd_layout)
            eager.step()
        for a, b in zip(eager_p, ours_p, strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-6)


def _weight_copies(opt: torch.optim.Optimizer) -> int:
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        opt.step()
    events = prof.events()
    return sum(1 for e in events if e.name == "aten::copy_" and e.input_shapes and e.input_shapes[0] == [8, 4, 3, 3])


def test_no_copies_of_channels_last_weights_and_torch_adam_resumes_its_state() -> None:
    params, torch_params = _params(), _params()
    ours = DenseFusedAdam(params, lr=1e-3)
    _grads(params, 0, False)
    ours.step()
    plain = torch.optim.Adam(torch_params, lr=1e-3, fused=True)
    _grads(torch_params, 0, False)
    plain.step()
    assert _weight_copies(plain) >= 3 and _weight_copies(ours) == 0  # torch's copies each channels_last weight
    ref = torch.optim.Adam(_params(), lr=1e-3, fused=True)
    ref.load_state_dict(ours.state_dict())  # the checkpoint format is torch's Adam's
    assert float(ref.state_dict()["state"][0]["step"]) == 2.0
    again = DenseFusedAdam(_params(), lr=1e-3)
    again.load_state_dict(ref.state_dict())
    assert torch.equal(again.state_dict()["state"][0]["exp_avg"], ours.state_dict()["state"][0]["exp_avg"])


def test_amsgrad_falls_back_to_torchs_own_step() -> None:
    ref_p, ours_p = _params(), _params()
    ref = torch.optim.Adam(ref_p, lr=1e-2, amsgrad=True, fused=True)
    ours = DenseFusedAdam(ours_p, lr=1e-2, amsgrad=True)
    for step in range(2):
        _grads(ref_p, step, False)
        _grads(ours_p, step, False)
        ref.step()
        ours.step()
    assert all(torch.equal(a, b) for a, b in zip(ref_p, ours_p, strict=True))


def test_cached_kernel_arguments_follow_a_resume_new_storage_and_a_gradient_layout_change() -> None:
    """The per-parameter aliases are cached between steps: a resumed state (new moment tensors) and a parameter given
    new storage must rebuild them, or the update would go to stale buffers; a gradient in another layout between
    cached steps is still applied as that gradient."""
    ref_p, ours_p = _params(), _params()
    ref = torch.optim.Adam(ref_p, lr=1e-2, fused=True)
    ours = DenseFusedAdam(ours_p, lr=1e-2)
    for step in range(5):
        if step == 2:
            ours.load_state_dict(copy.deepcopy(ref.state_dict()))  # new tensors replace ours (a resume)
        if step == 4:
            with torch.no_grad():
                ours_p[1].data = ours_p[1].data.clone(memory_format=torch.channels_last)  # new storage, same layout
        _grads(ref_p, step, odd_layout=False)
        _grads(ours_p, step, odd_layout=step == 3)
        ref.step()
        ours.step()
    for a, b in zip(ref_p, ours_p, strict=True):
        assert torch.equal(a, b)
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(ref.state[a][key], ours.state[b][key])
