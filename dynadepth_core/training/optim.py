"""torch's fused Adam without the per-step copies of channels_last parameters (issue #17).

``torch.optim.Adam(fused=True)`` runs one kernel over all parameters, but on the CPU it copies every tensor that is not
contiguous in the default (row-major) sense into a contiguous buffer and back, every step. A ``channels_last`` model
(``run.channels_last``, faster bf16 convolutions) has all its convolution weights in that layout: on the CPU preset the
copies took 4.5 ms of the 12 ms Adam step (``torch.profiler``, twenty-seventh session). Adam is elementwise, so the
update of a dense tensor does not depend on its layout: :class:`DenseFusedAdam` hands the fused kernel 1-D aliases of
each parameter, its gradient and its two moment buffers when all four share one dense layout, and the tensors
themselves otherwise. The state (``step``, ``exp_avg``, ``exp_avg_sq``) and ``state_dict`` are torch's Adam's, so
checkpoints resume either way; the values are bit-identical to ``Adam(fused=True)`` (test).

A gradient in another layout than its parameter (a row-major gradient set on a channels_last weight; autograd's own
gradients follow the parameter's layout) is copied into the parameter's layout first: torch's fused CPU kernel walks
the tensors in memory order, so it would apply such a gradient to the wrong elements (torch 2.13: 0.012 off the
non-fused Adam after one such step of the test's weights), and so would the aliases.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import torch
from torch.optim.adam import adam as _adam_functional

__all__ = ["DenseFusedAdam"]


def _dense_alias(t: torch.Tensor) -> torch.Tensor | None:
    """A 1-D alias of a row-major or channels_last tensor (dense, gap-free), or None."""
    if t.is_contiguous():
        return t.view(-1)
    if (t.dim() == 4 and t.is_contiguous(memory_format=torch.channels_last)) or (
            t.dim() == 5 and t.is_contiguous(memory_format=torch.channels_last_3d)):
        return t.as_strided((t.numel(),), (1,), t.storage_offset())
    return None


class _KernelArgs(NamedTuple):
    """What the fused kernel gets for one parameter, and the state it was built from (to tell when it is stale)."""

    exp_avg: torch.Tensor  # the state's tensors it was built from
    exp_avg_sq: torch.Tensor
    step: torch.Tensor
    param: torch.Tensor  # the kernel's: 1-D aliases, or the tensors themselves (``param is p``) when not one layout
    m1: torch.Tensor
    m2: torch.Tensor

    def fits(self, p: torch.Tensor, state: dict[str, Any]) -> bool:
        """Still valid: the same state tensors (no resume replaced them) and the parameter's storage (no ``p.data =``,
        no ``.to()`` after the optimizer was built)."""
        return (self.exp_avg is state["exp_avg"] and self.exp_avg_sq is state["exp_avg_sq"]
                and self.step is state["step"] and self.param.data_ptr() == p.data_ptr())


class DenseFusedAdam(torch.optim.Adam):
    """``torch.optim.Adam(..., fused=True)`` that steps dense non-contiguous tensors through 1-D aliases (module
    docstring). Anything this does not cover (amsgrad, CUDA, a grad scaler, a closure, differentiable or capturable
    Adam) is torch's own step."""

    def __init__(self, params: Any, **kwargs: Any) -> None:
        kwargs["fused"] = True
        super().__init__(params, **kwargs)
        self._kernel_args: dict[torch.Tensor, _KernelArgs] = {}  # per parameter, rebuilt when stale

    def _plain(self, closure: Callable[[], Any] | None, kwargs: dict[str, Any]) -> bool:
        if closure is not None or kwargs:
            return True
        for group in self.param_groups:
            if group["amsgrad"] or group["capturable"] or group["differentiable"]:
                return True
            if any(p.device.type != "cpu" for p in group["params"]):
                return True
        return False

    @staticmethod
    def _build_args(p: torch.Tensor, state: dict[str, Any]) -> _KernelArgs:
        """The fused kernel's tensors for ``p``: 1-D aliases when the parameter and both moments share one dense
        layout (its gradient is given that layout in :meth:`step`), else the tensors themselves."""
        trio = [p, state["exp_avg"], state["exp_avg_sq"]]
        aliases = [_dense_alias(t) for t in trio]
        flat: list[torch.Tensor] = [a for a in aliases if a is not None]
        if len(flat) != 3 or len({t.stride() for t in trio}) != 1:
            flat = trio
        return _KernelArgs(state["exp_avg"], state["exp_avg_sq"], state["step"], *flat)

    @torch.no_grad()
    def step(self, closure: Callable[[], Any] | None = None, **kwargs: Any) -> Any:  # type: ignore[override]
        if self._plain(closure, kwargs):
            return super().step(closure, **kwargs)
        for group in self.param_groups:
            params: list[torch.Tensor] = []
            grads: list[torch.Tensor] = []
            m1: list[torch.Tensor] = []
            m2: list[torch.Tensor] = []
            steps: list[torch.Tensor] = []
            for p in group["params"]:
                if p.grad is None:
                    continue
                if p.grad.is_sparse:
                    raise RuntimeError("Adam does not support sparse gradients")
                state = self.state[p]
                if len(state) == 0:  # as torch's Adam._init_group for fused: a float32 step on the device
                    state["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
                    state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                args = self._kernel_args.get(p)
                if args is None or not args.fits(p, state):
                    args = self._kernel_args[p] = self._build_args(p, state)
                grad = p.grad
                if grad.stride() != p.stride():  # the kernel walks memory: the gradient in the parameter's layout
                    grad = torch.empty_like(p).copy_(grad)
                if args.param is p:  # not one dense layout: the fused kernel's own path
                    grads.append(grad)
                else:
                    grads.append(grad.as_strided((p.numel(),), (1,), grad.storage_offset()))
                params.append(args.param)
                m1.append(args.m1)
                m2.append(args.m2)
                steps.append(state["step"])
            if not params:
                continue
            beta1, beta2 = group["betas"]
            _adam_functional(
                params, grads, m1, m2, [], steps, foreach=False, capturable=False, differentiable=False, fused=True,
                grad_scale=None, found_inf=None, has_complex=False,
                decoupled_weight_decay=bool(group.get("decoupled_weight_decay", False)), amsgrad=False,
                beta1=beta1, beta2=beta2, lr=group["lr"], weight_decay=group["weight_decay"], eps=group["eps"],
                maximize=group["maximize"],
            )
        return None
