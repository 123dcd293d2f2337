"""torch's fused Adam without the per-step copies of channels_last parameters (issue #17).

``torch.optim.Adam(fused=True)`` runs one kernel over all parameters, but on the CPU it copies every tensor that is not
contiguous in the default (row-major) sense into a contiguous buffer and back, every step. A ``channels_last`` model
(``run.channels_last``, faster bf16 convolutions) has all its convolution weights in that layout: on the CPU preset the
copies took 4.5 ms of the 12 ms Adam step (``torch.profiler``, twenty-seventh session). Adam is elementwise, so the
update of a dense tensor does not depend on its layout: :class:`DenseFusedAdam` hands the fused kernel 1-D aliases of
each parameter, its gradient and its two moment buffers when all four share one dense layout, and the tensors
themselves otherwise. The state (``step``, ``exp_avg``, ``exp_avg_sq``) and ``state_dict`` are torch's Adam's, so
checkpoints resume either way; the values are bit-identical to ``Adam(fused=True)`` (test).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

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


class DenseFusedAdam(torch.optim.Adam):
    """``torch.optim.Adam(..., fused=True)`` that steps dense non-contiguous tensors through 1-D aliases (module
    docstring). Anything this does not cover (amsgrad, CUDA, a grad scaler, a closure, differentiable or capturable
    Adam) is torch's own step."""

    def __init__(self, params: Any, **kwargs: Any) -> None:
        kwargs["fused"] = True
        super().__init__(params, **kwargs)
        # per parameter: (exp_avg, exp_avg_sq, step, the layout's stride, the kernel's p / exp_avg / exp_avg_sq);
        # rebuilt when the state's tensors are replaced (load_state_dict), the parameter's storage is (``p.data =``,
        # a ``.to()`` after the optimizer was built) or a gradient's layout differs
        self._kernel_args: dict[torch.Tensor, tuple[Any, ...]] = {}

    def _plain(self, closure: Callable[[], Any] | None, kwargs: dict[str, Any]) -> bool:
        if closure is not None or kwargs:
            return True
        for group in self.param_groups:
            if group["amsgrad"] or group["capturable"] or group["differentiable"]:
                return True
            if any(p.device.type != "cpu" for p in group["params"]):
                return True
        return False

    def _build_args(self, p: torch.Tensor, state: dict[str, Any]) -> tuple[Any, ...]:
        """The fused kernel's tensors for ``p``: 1-D aliases when the parameter, its gradient and both moments share
        one dense layout, else the tensors themselves (``args[4] is p``)."""
        assert p.grad is not None
        quad = [p, p.grad, state["exp_avg"], state["exp_avg_sq"]]
        aliases = [_dense_alias(t) for t in quad]
        flat: list[torch.Tensor] = [a for a in aliases if a is not None]
        if len(flat) != 4 or len({t.stride() for t in quad}) != 1:
            flat = quad
        args = (state["exp_avg"], state["exp_avg_sq"], state["step"], p.grad.stride(), flat[0], flat[2], flat[3])
        self._kernel_args[p] = args
        return args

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
                if (args is None or args[0] is not state["exp_avg"] or args[1] is not state["exp_avg_sq"]
                        or args[2] is not state["step"] or args[3] != p.grad.stride()
                        or args[4].data_ptr() != p.data_ptr()):
                    args = self._build_args(p, state)
                if args[4] is p:  # not one dense layout: the fused kernel's own (copying) path
                    grads.append(p.grad)
                else:
                    grads.append(p.grad.as_strided((p.numel(),), (1,), p.grad.storage_offset()))
                params.append(args[4])
                m1.append(args[5])
                m2.append(args[6])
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
