"""Run-time decisions of an estimator that serves a live stream (the ROS node): model, threads, warm-up.

These used to live in the node; they are estimator policy, so ``replay``/benchmarks can share them:

* **checkpoint fallback**: ``checkpoint: null`` means the shipped model; when it is not installed the
  estimator runs an untrained random model and says so loudly (depth is meaningless);
* **thread policy**: ``threads = 0`` (auto) gives torch the cores this process may use less one
  (an OpenMP region waits for its slowest thread: on 2 cores one torch thread beside the executor,
  DDS and the camera driver is faster than two; docs/PERFORMANCE.md). torch's intra-op thread count
  is process-wide: only a process that owns its process (the node) should call this;
* **warm-up**: one depth + pose pass on a black frame (:meth:`Estimator.warm_up`), so the first real
  frame is not slowed by lazy initialisation.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch

from dynadepth_core.estimator.config import RANDOM_CHECKPOINT, EstimatorConfig
from dynadepth_core.estimator.estimator import Estimator
from dynadepth_core.estimator.inference import available_cores


@dataclass
class RuntimeEstimator:
    """An estimator built for a live stream, with what was decided on the way."""

    estimator: Estimator
    config: EstimatorConfig  # as used (after the checkpoint fallback)
    threads: int  # torch intra-op threads now in effect
    model_description: str  # the checkpoint path, or "random"
    errors: list[str] = field(default_factory=list)  # say these loudly (e.g. an untrained model runs)
    notes: list[str] = field(default_factory=list)  # informational (e.g. warm-up skipped)


def resolve_threads(threads: int) -> int:
    """``threads`` (0 = auto: the cores this process may use, less one, at least 1) -> torch intra-op threads."""
    if threads > 0:
        return int(threads)
    return max(1, available_cores() - 1)


def apply_thread_policy(threads: int) -> int:
    """Set torch's process-wide intra-op threads per :func:`resolve_threads`; returns the count in effect."""
    wanted = resolve_threads(threads)
    if torch.get_num_threads() != wanted:
        torch.set_num_threads(wanted)
    return int(torch.get_num_threads())


def with_checkpoint_fallback(config: EstimatorConfig) -> tuple[EstimatorConfig, str | None]:
    """``config`` with ``checkpoint = "random"`` when it asks for the shipped model and none is installed.

    Returns the config to use and the error to report (None when nothing was replaced).
    """
    if config.checkpoint is not None:
        return config, None
    from dynadepth_core.training.checkpoint import default_checkpoint_path

    path = default_checkpoint_path()
    if path.is_file():
        return config, None
    error = (f"the shipped model {path} is not installed: running an UNTRAINED random model (depth is "
             "meaningless); set the checkpoint parameter to a trained .pt file")
    return dataclasses.replace(config, checkpoint=RANDOM_CHECKPOINT), error


def build_runtime_estimator(config: EstimatorConfig, threads: int = 0, warm_up: bool = True) -> RuntimeEstimator:
    """Checkpoint fallback, thread policy, the estimator, and its warm-up (module docstring)."""
    config, error = with_checkpoint_fallback(config)
    n_threads = apply_thread_policy(threads)
    estimator = Estimator(config)
    out = RuntimeEstimator(estimator, config, n_threads, str(estimator.meta.get("checkpoint", config.checkpoint)))
    if error is not None:
        out.errors.append(error)
    if warm_up:
        note = estimator.warm_up()
        if note is not None:
            out.notes.append(note)
    return out
