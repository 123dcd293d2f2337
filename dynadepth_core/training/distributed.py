"""Process-group helpers for ``torchrun`` (DistributedDataParallel: gloo on CPU, nccl on GPU).

``torchrun --nproc_per_node N`` (and multi-node with ``--nnodes M --rdzv-backend c10d
--rdzv-endpoint HOST:PORT``) sets ``RANK``, ``LOCAL_RANK`` and ``WORLD_SIZE``; without them the
trainer runs as a single process and nothing here touches ``torch.distributed``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from dynadepth_core.training.errors import TrainingError


@dataclass(frozen=True)
class DistInfo:
    """Rank of this process, number of processes, local rank (GPU index) and the device."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        """True on rank 0 (the only rank that logs and writes checkpoints)."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        """True when running under torchrun with more than one process."""
        return self.world_size > 1


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> cuda:local_rank if available else cpu; ``cuda`` without a GPU raises."""
    if name not in ("auto", "cpu", "cuda"):
        raise TrainingError(f"--device must be auto, cpu or cuda, got {name!r}")
    if name == "cpu" or (name == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise TrainingError("--device cuda was requested but torch sees no CUDA device; use --device cpu or auto")
    return torch.device("cuda", local_rank)


def cpu_has_native_bf16() -> bool:
    """True if oneDNN runs bf16 convolutions natively on this CPU (AVX512-BF16 or AMX).

    Elsewhere (AVX2-only CPUs, e.g. this project's AMD EPYC VM) bf16 autocast sends every
    convolution to ATen's reference ``_slow_conv2d`` kernels: 3-6x slower than fp32 (profile in
    docs/PERFORMANCE.md, "Training step profile").
    """
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch build without oneDNN
        return False


def amp_precision(requested: str, device: torch.device) -> tuple[str, str | None]:
    """The precision a run really uses for ``run.precision = requested`` on ``device``, and why it differs.

    ``bf16`` on a CPU without native bf16 runs ``fp32`` (see :func:`cpu_has_native_bf16`); ``fp16``
    on the CPU runs ``fp32`` (CPU fp16 autocast has no fast kernels). Returns ``(precision, reason)``,
    reason None when the request is kept.
    """
    if device.type == "cpu" and requested == "bf16" and not cpu_has_native_bf16():
        return "fp32", (
            "run.precision bf16: this CPU has no native bf16 (AVX512-BF16/AMX), so bf16 convolutions would "
            "run 3-6x slower than fp32; training in fp32 (set run.precision: fp32 to silence this)"
        )
    if device.type == "cpu" and requested == "fp16":
        return "fp32", "run.precision fp16 is CUDA only; training in fp32 on the CPU"
    return requested, None


def init_distributed(device_name: str) -> DistInfo:
    """Initialise the process group if launched by torchrun; returns this process's :class:`DistInfo`."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(device_name, local)
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend=backend)
    return DistInfo(rank, world, local, device)


def all_reduce_flag(flag: bool, info: DistInfo) -> bool:
    """True if ``flag`` is True on any rank (so all ranks take the same branch)."""
    if not info.distributed:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=info.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def barrier(info: DistInfo) -> None:
    """Synchronise all ranks (no-op for one process)."""
    if info.distributed:
        dist.barrier()


def shutdown(info: DistInfo) -> None:
    """Destroy the process group if this module created one."""
    if info.distributed and dist.is_initialized():
        dist.destroy_process_group()
