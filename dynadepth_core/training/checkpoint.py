"""Checkpoints: atomic save, ``torch.load(weights_only=True)`` load, shipped model paths.

A checkpoint is a plain dict of tensors, numbers, strings, lists and dicts, so it loads with
``weights_only=True`` (no pickled code):

``format`` (:data:`FORMAT`), ``model_config`` (``ModelConfig.to_dict()``, including the input
resolution), ``model_state`` (fp32 or fp16 tensors), ``train_config`` (the resolved training config),
``meta`` (step, wall time, data seeds, command...), and for resuming ``optimizer``, ``scheduler``,
``rng`` (torch/numpy/python states as tensors/lists), ``sampler`` (epoch/offset), ``scaler``.
Shipped models keep only what inference needs (:func:`export_inference_checkpoint`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from dynadepth_core.nets.errors import NetError
from dynadepth_core.nets.model import DynaDepthModel, ModelConfig, build_model
from dynadepth_core.training.errors import CheckpointError

FORMAT = "dynadepth-checkpoint-v1"
MODELS_DIR = Path(__file__).resolve().parents[1] / "models"


def default_checkpoint_path() -> Path:
    """The shipped DynaDepth model used by default by eval, replay and the node."""
    return MODELS_DIR / "dynadepth_default.pt"


def baseline_checkpoint_path() -> Path:
    """The shipped vision-only (monodepth2-style) baseline trained with the same budget."""
    return MODELS_DIR / "vision_only.pt"


def atomic_torch_save(obj: dict[str, Any], path: str | Path) -> None:
    """``torch.save`` to a temp file in the same directory, fsync, then ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    for stale in path.parent.glob(f".{path.name}.tmp*"):  # left by a writer that was killed mid-write
        if stale != tmp:
            stale.unlink(missing_ok=True)
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        reason = err.strerror or str(err)
        raise CheckpointError(f"cannot write checkpoint {path}: {reason}; the previous checkpoint is kept") from err
    finally:
        if tmp.exists():
            tmp.unlink()


def plain(obj: Any) -> Any:
    """Recursively convert ``obj`` to what ``torch.load(weights_only=True)`` accepts (others -> str)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    if obj is None or isinstance(obj, bool | int | float | torch.Tensor) or type(obj) is str:
        return obj
    return str(obj)


def save_checkpoint(
    path: str | Path,
    model: DynaDepthModel,
    train_config: dict[str, Any] | None = None,
    meta: dict[str, Any] | None = None,
    resume_state: dict[str, Any] | None = None,
    half: bool = False,
) -> None:
    """Write a checkpoint atomically. ``resume_state``: optimizer/scheduler/rng/sampler dicts.

    ``half`` stores floating-point weights as fp16 (shipped models); BatchNorm counters stay int.
    """
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    if half:
        state = {k: (v.half() if v.is_floating_point() else v) for k, v in state.items()}
    ckpt: dict[str, Any] = {
        "format": FORMAT,
        "model_config": model.cfg.to_dict(),
        "model_state": state,
        "train_config": plain(train_config or {}),
        "meta": plain(dict(meta or {})),
    }
    if resume_state:
        ckpt.update(resume_state)
    atomic_torch_save(ckpt, path)


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load the raw checkpoint dict with ``weights_only=True``; raises :class:`CheckpointError`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"checkpoint {path} does not exist; train one with `dynadepth train` or pass --checkpoint"
        )
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises several types for corrupt / pickled-code files
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise CheckpointError(
            f"cannot load checkpoint {path}: {first} (only plain-tensor checkpoints load: weights_only=True)"
        ) from err
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        found = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(
            f"{path} is not a {FORMAT} checkpoint (format {found!r}); it was not written by dynadepth train"
        )
    for key in ("model_config", "model_state"):
        if key not in ckpt:
            raise CheckpointError(f"checkpoint {path} lacks '{key}'; the file is incomplete")
    return ckpt


def model_from_checkpoint_dict(
    ckpt: dict[str, Any], source: str = "<checkpoint>"
) -> tuple[DynaDepthModel, ModelConfig]:
    """Rebuild the model of ``ckpt['model_config']`` and load its weights (fp32)."""
    try:
        cfg = ModelConfig.from_dict(ckpt["model_config"])
    except (NetError, TypeError) as err:
        raise CheckpointError(f"{source}: model config does not match this version of dynadepth: {err}") from err
    model = build_model(cfg)
    state = {k: (v.float() if v.is_floating_point() else v) for k, v in ckpt["model_state"].items()}
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    bad = [
        f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}"
        for k in own
        if k in state and state[k].shape != own[k].shape
    ]
    if missing or unexpected or bad:
        raise CheckpointError(
            f"{source}: weights do not match the model config (missing {missing[:3]}, unexpected {unexpected[:3]}, "
            f"shape {bad[:3]}); the checkpoint is from another model layout"
        )
    model.load_state_dict(state)
    return model, cfg


def load_model(
    path: str | Path,
    device: str | torch.device = "cpu",
    expect_size: tuple[int, int] | None = None,
) -> tuple[DynaDepthModel, ModelConfig, dict[str, Any]]:
    """Load a checkpoint for inference -> ``(model in eval mode on device, ModelConfig, meta)``.

    ``expect_size`` (height, width): raise :class:`CheckpointError` if the model was trained at
    another input resolution. ``meta`` gains ``input_size`` and ``train_config``.
    """
    ckpt = read_checkpoint(path)
    model, cfg = model_from_checkpoint_dict(ckpt, str(path))
    if expect_size is not None and tuple(expect_size) != (cfg.height, cfg.width):
        raise CheckpointError(
            f"{path} was trained at {cfg.width}x{cfg.height} but {expect_size[1]}x{expect_size[0]} was expected; "
            "use a checkpoint of that resolution or let the model resize its input"
        )
    meta = dict(ckpt.get("meta", {}))
    meta["input_size"] = [cfg.height, cfg.width]
    meta["train_config"] = ckpt.get("train_config", {})
    model.to(device).eval()
    return model, cfg, meta


def export_inference_checkpoint(
    src: str | Path, dst: str | Path, extra_meta: dict[str, Any] | None = None, half: bool = True
) -> None:
    """Copy a training checkpoint without optimizer/RNG state (fp16 weights by default) to ``dst``."""
    ckpt = read_checkpoint(src)
    model, _ = model_from_checkpoint_dict(ckpt, str(src))
    meta = {**ckpt.get("meta", {}), **(extra_meta or {})}
    save_checkpoint(dst, model, ckpt.get("train_config", {}), meta, half=half)
