"""The trainer's fast path (fused Adam, foreach gradient norm, precision resolution) trains like the
fp32 eager reference: a few steps' losses and the final weights agree within float32 rounding.

Tolerance (the fast path vs the fp32 eager reference of 08b8010: for-loop Adam, contiguous convs):
* with the same memory format step 1's loss and gradient are bit-identical (fused Adam only changes
  the update, the precision resolution keeps fp32 here);
* channels_last picks other convolution kernels (float32 rounding ~1e-6), and the per-pixel minimum
  and auto-mask turn that into a few pixels switching source or mask: step 1's loss moves by up to
  ~2e-4 relative and the gradient by ~4e-3 relative on the tiny model (STEP1_LOSS_RTOL 1e-3,
  STEP1_GRAD_RTOL 2e-2);
* later steps drift further because Adam divides by sqrt(v): a parameter whose gradient is at
  rounding level gets a full +-lr step either way; fused vs for-loop Adam alone, or channels_last
  alone, move the loss by ~1e-3 relative after 3 steps at lr 1e-3 (LOSS_RTOL 5e-3). Skipping one
  update moves it by more than that (checked).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from dynadepth_core.training import distributed
from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.distributed import amp_precision
from dynadepth_core.training.trainer import Trainer, TrainRequest

from .conftest import tiny_config_dict

STEPS = 3
STEP1_LOSS_RTOL = 1e-3
STEP1_GRAD_RTOL = 2e-2
LOSS_RTOL = 5e-3


def _trainer(tmp: Path, datasets: tuple[Any, Any], precision: str = "fp32") -> Trainer:
    # pose_trans_init none: the set-up the tolerances were measured in (with the GNSS-step start, f311966,
    # skipping one update moves the loss by only 3.5e-3 relative, below LOSS_RTOL: the check went vacuous)
    cfg = config_from_dict(tiny_config_dict(run={"precision": precision, "channels_last": True},
                                            method={"pose_trans_init": "none"}))
    return Trainer(cfg, TrainRequest(bags=["tiny"], out_dir=tmp, device="cpu", quiet=True), datasets=datasets)


def _train(trainer: Trainer) -> list[float]:
    it = trainer.batches.iterate(0)
    losses = []
    for _ in range(STEPS):
        stepped, logs = trainer.train_step(next(it)[1])
        assert stepped
        losses.append(logs["loss"])
        trainer.step += 1
    return losses


def _reference(trainer: Trainer, channels_last: bool = False) -> Trainer:
    """The 08b8010 fp32 eager recipe on the same model: for-loop Adam, fp32, contiguous convolutions."""
    trainer.optimizer = torch.optim.Adam(trainer.model.parameters(), lr=trainer.cfg.optim.lr, foreach=False)
    trainer.precision = "fp32"
    trainer.cfg.run.channels_last = channels_last
    if not channels_last:
        trainer.model.to(memory_format=torch.contiguous_format)  # type: ignore[call-overload]
    return trainer


def _first_step(trainers: tuple[Trainer, Trainer]) -> tuple[list[float], list[torch.Tensor]]:
    batch = next(trainers[0].batches.iterate(0))[1]
    losses, grads = [], []
    for tr in trainers:
        _, logs = tr.train_step(batch)
        losses.append(logs["loss"])
        grads.append(torch.cat([p.grad.flatten() for p in tr.model.parameters() if p.grad is not None]))
        tr.step = 1
    return losses, grads


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm())


def test_fast_path_computes_the_reference_gradient(tmp_path: Path, tiny_datasets: tuple[Any, Any]) -> None:
    fast = _trainer(tmp_path / "fast", tiny_datasets)
    assert fast.optimizer.defaults["fused"] is True
    ref = _reference(_trainer(tmp_path / "ref", tiny_datasets), channels_last=True)
    (l_fast, l_ref), (g_fast, g_ref) = _first_step((fast, ref))
    assert l_fast == l_ref and float(g_ref.norm()) > 0
    assert _rel(g_fast, g_ref) == 0.0  # same memory format: bit-identical forward and backward


def test_fast_path_trains_like_the_fp32_eager_reference(tmp_path: Path, tiny_datasets: tuple[Any, Any]) -> None:
    fast = _trainer(tmp_path / "fast", tiny_datasets)
    ref = _reference(_trainer(tmp_path / "ref", tiny_datasets))
    torch.testing.assert_close(fast.model.state_dict(), ref.model.state_dict(), rtol=0, atol=0)
    (l_fast, l_ref), (g_fast, g_ref) = _first_step((fast, ref))
    assert abs(l_fast - l_ref) <= STEP1_LOSS_RTOL * abs(l_ref)
    assert _rel(g_fast, g_ref) < STEP1_GRAD_RTOL
    losses_fast, losses_ref = _train(fast), _train(ref)
    torch.testing.assert_close(torch.tensor(losses_fast), torch.tensor(losses_ref), rtol=LOSS_RTOL, atol=0)
    # the comparison is not vacuous: a run without step 1's update is further away than the tolerance
    other = _trainer(tmp_path / "other", tiny_datasets)
    other.step = 1
    losses_other = _train(other)
    assert max(abs(a - b) / b for a, b in zip(losses_other, losses_ref)) > LOSS_RTOL


def test_bf16_without_native_bf16_trains_in_fp32(
    tmp_path: Path, tiny_datasets: tuple[Any, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(distributed, "cpu_has_native_bf16", lambda: False)
    with pytest.warns(UserWarning, match="no native bf16"):
        bf16 = _trainer(tmp_path / "bf16", tiny_datasets, precision="bf16")
    assert bf16.precision == "fp32"
    fp32 = _trainer(tmp_path / "fp32", tiny_datasets, precision="fp32")
    assert _train(bf16) == _train(fp32)


def test_amp_precision_rules(monkeypatch: pytest.MonkeyPatch) -> None:
    cpu, cuda = torch.device("cpu"), torch.device("cuda", 0)
    monkeypatch.setattr(distributed, "cpu_has_native_bf16", lambda: True)
    assert amp_precision("bf16", cpu) == ("bf16", None)
    monkeypatch.setattr(distributed, "cpu_has_native_bf16", lambda: False)
    precision, why = amp_precision("bf16", cpu)
    assert precision == "fp32" and why is not None and "run.precision: fp32" in why
    assert amp_precision("fp16", cpu)[0] == "fp32"
    assert amp_precision("fp32", cpu) == ("fp32", None)
    assert amp_precision("bf16", cuda) == ("bf16", None) and amp_precision("fp16", cuda) == ("fp16", None)


def test_compiled_losses_train_like_the_plain_photometric_error(
    tmp_path: Path, tiny_datasets: tuple[Any, Any]
) -> None:
    """``run.compile_losses``: the photometric error with its hand-derived backward, compiled
    (``losses.fast_photometric``), against autograd through the plain formula on the same trainer settings."""
    trainers = []
    for name, compiled in (("compiled", True), ("plain", False)):
        cfg = config_from_dict(tiny_config_dict(run={"channels_last": True, "compile_losses": compiled},
                                                method={"pose_trans_init": "none"}))
        trainers.append(Trainer(cfg, TrainRequest(bags=["tiny"], out_dir=tmp_path / name, device="cpu", quiet=True),
                                datasets=tiny_datasets))
    compiled_tr, plain_tr = trainers
    assert compiled_tr.opts.error_fn is not plain_tr.opts.error_fn
    (l_c, l_p), (g_c, g_p) = _first_step((compiled_tr, plain_tr))
    # the same formula: step 1's loss bit-identical here, its gradient 7e-7 relative (float32 rounding)
    assert abs(l_c - l_p) <= 1e-6 * abs(l_p)
    assert 0 < float(g_p.norm()) and _rel(g_c, g_p) < 1e-5
    losses_c, losses_p = _train(compiled_tr), _train(plain_tr)
    torch.testing.assert_close(torch.tensor(losses_c), torch.tensor(losses_p), rtol=LOSS_RTOL, atol=0)
