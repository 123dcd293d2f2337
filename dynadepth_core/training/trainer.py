"""The training loop: one process, or many under ``torchrun`` (DDP, rank-0 logging/checkpoints).

Orchestration only; the maths is in :mod:`.step` (nets -> ego-motion -> warps -> loss), the data
plumbing in :mod:`.data`. A run directory holds ``config.yaml`` (resolved), ``metrics.csv``,
``tensorboard/``, ``checkpoints/last.pt`` (atomic, every ``run.checkpoint_every`` steps and at the
end), ``model.pt`` (inference weights at the end), ``run.json`` (summary) and ``train.log`` when the
CLI is redirected there.

Exact resume: the checkpoint carries model, Adam state, the step (the learning-rate schedule is a
pure function of the step), RNG states and the data position; batch order and augmentation are
pure functions of (seed, step, rank), so ``--resume`` continues with the very batch the killed
run would have drawn next.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import random
import sys
import time
import warnings
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import Dataset
from tqdm import tqdm

from dynadepth_core.data.sample import Sample
from dynadepth_core.data.schema import DEFAULT_TOPICS
from dynadepth_core.ekf import EkfConfig, EkfError
from dynadepth_core.files import write_text_atomic
from dynadepth_core.geometry.warp import inverse_warp
from dynadepth_core.imu.types import ImuNoise
from dynadepth_core.losses import LossWeights, photometric_error
from dynadepth_core.losses.fast_photometric import fast_photometric_error
from dynadepth_core.nets.errors import NetError
from dynadepth_core.nets.model import DynaDepthModel, ModelConfig, build_model
from dynadepth_core.nets.resnet import load_imagenet_weights
from dynadepth_core.training.alignment_table import AlignmentTable
from dynadepth_core.training.checkpoint import read_checkpoint, save_checkpoint
from dynadepth_core.training.config import TrainConfig, save_config
from dynadepth_core.training.data import (
    CachedDataset,
    ResumableBatches,
    augment,
    keep_heap_for_steps,
    open_bag_dataset,
    paste_patches,
)
from dynadepth_core.training.distributed import (
    DistInfo,
    all_reduce_flag,
    amp_precision,
    barrier,
    init_distributed,
    shutdown,
)
from dynadepth_core.training.errors import TrainingError
from dynadepth_core.training.logger import RunLogger
from dynadepth_core.training.optim import DenseFusedAdam
from dynadepth_core.training.step import StepOptions, TrainForward, compute_losses, pose_derotation
from dynadepth_core.training.validation import saturation_message, validate_depth
from dynadepth_core.training.velocity import NhcParams, mean_gnss_step

LOG = logging.getLogger("dynadepth.train")


@dataclass
class TrainRequest:
    """What the CLI asks for (everything beside the config file)."""

    bags: list[str]
    out_dir: Path
    val_bags: list[str] = field(default_factory=list)
    resume: bool = False
    max_steps: int | None = None
    device: str = "auto"
    command: str = ""
    quiet: bool = False
    init_from: Path | None = None


def step_options(cfg: TrainConfig) -> StepOptions:
    """The per-step switches of a config."""
    m, lw = cfg.method, cfg.loss
    return StepOptions(
        weights=LossWeights(lw.smoothness, lw.imu_photo, lw.consistency, lw.vg, lw.ssim_alpha,
                            lw.geometry_consistency, lw.occlusion_invariance),
        imu_photo=m.imu_photo,
        consistency=m.consistency,
        vg=m.vg,
        use_ekf=m.use_ekf,
        velocity_source=m.velocity_source,
        gnss_velocity=m.gnss_velocity,
        nhc=NhcParams(m.nhc_frac, m.nhc_floor_mps),
        imu_accel=m.imu_accel,
        gyro_fallback=m.velocity_source == "imu" and m.align_gyro_fallback,
        gyro_rotation=m.gyro_rotation,
        automask=lw.automask,
        ekf=EkfConfig(
            var_vel=cfg.ekf.var_vel,
            var_grav=cfg.ekf.var_grav,
            var_bias_gyro=cfg.ekf.var_bias_gyro,
            var_bias_accel=cfg.ekf.var_bias_accel,
            check_finite=False,
        ),
        ekf_dtype=torch.float64 if cfg.ekf.dtype == "float64" else torch.float32,
        # compiled, with a hand-derived backward (losses/fast_photometric.py): the same values; the forward ~5x,
        # the two-input consistency call's forward + backward 1.4x faster
        error_fn=fast_photometric_error if cfg.run.compile_losses else photometric_error,
        warp_fn=functools.partial(inverse_warp, compiled=cfg.run.compile_losses),  # its geometry compiled
    )


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """Paper schedule scaled to the budget: lr, then lr x decay_factor from ``decay_at * max_steps``."""
    decay_step = round(cfg.optim.decay_at * cfg.optim.max_steps)
    return cfg.optim.lr * (cfg.optim.decay_factor if step >= decay_step else 1.0)


def rng_state() -> dict[str, Any]:
    """torch / numpy / python RNG states as checkpoint-safe values (tensors, lists, ints)."""
    np_state: tuple[Any, ...] = tuple(np.random.get_state(legacy=True))  # noqa: NPY002 (legacy global RNG)
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": [
            np_state[0],
            torch.from_numpy(np.asarray(np_state[1]).astype(np.int64)),
            int(np_state[2]),
            int(np_state[3]),
            float(np_state[4]),
        ],
        "python": [*random.getstate()[1], random.getstate()[0]],
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(  # noqa: NPY002
        (
            str(n[0]),
            n[1].numpy().astype(np.uint32),
            int(n[2]),
            int(n[3]),
            float(n[4]),
        )
    )
    py = state["python"]
    random.setstate((int(py[-1]), tuple(int(x) for x in py[:-1]), None))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def step_generator(seed: int, step: int, rank: int) -> torch.Generator:
    """The augmentation RNG of one step on one rank (a pure function of its arguments)."""
    return torch.Generator().manual_seed((seed * 1_000_003 + step * 7919 + rank * 104_729) % (2**63))


class Trainer:
    """Builds everything from a :class:`TrainConfig` and runs the loop (see module docstring)."""

    def __init__(
        self,
        cfg: TrainConfig,
        req: TrainRequest,
        datasets: tuple[Dataset[Sample], Dataset[Sample] | None] | None = None,
    ):
        if req.max_steps is not None:
            cfg.optim.max_steps = int(req.max_steps)
        opts = step_options(cfg)
        if not opts.needs_vg_nets and cfg.model.vg_net != "none":
            cfg.model.vg_net = "none"  # no velocity/gravity nets to train: do not build (or ship) them
        cfg.validate()
        self.cfg, self.req, self.opts = cfg, req, opts
        self.info: DistInfo = init_distributed(req.device)
        if cfg.run.num_threads > 0:
            torch.set_num_threads(cfg.run.num_threads)
        if cfg.run.keep_heap:
            keep_heap_for_steps()
        self.run_dir = req.out_dir
        self.ckpt_path = self.run_dir / "checkpoints" / "last.pt"
        if self.info.is_main:
            if not req.resume and self.ckpt_path.exists():
                raise TrainingError(
                    f"{self.run_dir} already holds a run (checkpoints/last.pt); pass --resume to continue it "
                    "or choose a new --out directory"
                )
            (self.run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        barrier(self.info)
        if req.resume and not self.ckpt_path.exists():
            raise TrainingError(f"--resume: no checkpoint at {self.ckpt_path}; start without --resume")
        self.noise = ImuNoise()
        if cfg.data.imu_noise_file:
            from dynadepth_core.imu.config import load_imu_noise

            self.noise = load_imu_noise(cfg.data.imu_noise_file)

        torch.manual_seed(cfg.run.seed)
        np.random.seed(cfg.run.seed % (2**32))  # noqa: NPY002 (legacy global RNG, for user code)
        random.seed(cfg.run.seed)
        self.model: DynaDepthModel = build_model(cfg.model)
        self.step = 0
        self.pose_trans_init: list[float] | None = None  # [m] the translation head's start (a fresh run)
        if cfg.run.imagenet_weights:
            load_imagenet_weights(self.model.depth_encoder, cfg.run.imagenet_weights)
            load_imagenet_weights(self.model.pose_net.encoder, cfg.run.imagenet_weights)
        if req.init_from is not None:
            if req.resume:
                raise TrainingError(
                    "--init-from starts a new run from a checkpoint's weights; do not combine it with --resume"
                )
            self._warm_start(Path(req.init_from))
        self.model.to(self.info.device)
        if cfg.run.channels_last:
            self.model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self.forward: nn.Module = TrainForward(self.model, opts.needs_vg_nets, opts.weights.geometry > 0,
                                               opts.weights.occlusion > 0)
        if self.info.distributed:
            ids = [self.info.device.index] if self.info.device.type == "cuda" else None
            self.forward = DistributedDataParallel(self.forward, device_ids=ids)
        # fused: one kernel for all parameters instead of ~10 ops per tensor (CPU and CUDA); on the CPU without
        # copying the channels_last weights every step (training/optim.py)
        self.optimizer = DenseFusedAdam(self.model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
        self.precision, why = amp_precision(cfg.run.precision, self.info.device)
        if why is not None and self.info.is_main:
            warnings.warn(why, stacklevel=2)
        use_scaler = self.precision == "fp16" and self.info.device.type == "cuda"
        self.scaler = torch.amp.GradScaler("cuda") if use_scaler else None
        if req.resume:
            self._load_resume()

        if datasets is None:
            datasets = self._open_datasets()
        self.train_set, self.val_set = datasets
        m = cfg.method
        self.align_table: AlignmentTable | None = (
            AlignmentTable(m.align_window, m.align_stride, m.align_min_condition, reweight=m.align_reweight,
                           axis_gains=m.align_axis_gains, speed_sigma=m.align_speed_sigma,
                           translation=m.align_translation)
            if cfg.uses_imu and m.velocity_source == "imu"
            else None
        )
        align_state = getattr(self, "_align_state", None)
        if self.align_table is not None and isinstance(align_state, dict):
            self.align_table.load_state_dict(align_state)
        if not req.resume and req.init_from is None:
            self._init_pose_translation()
        self.batches = ResumableBatches(
            self.train_set, cfg.optim.batch_size, cfg.run.seed, self.info.rank, self.info.world_size
        )

    # ------------------------------------------------------------------ set-up helpers
    def _init_pose_translation(self) -> None:
        """``method.pose_trans_init``: start the translation head at the bags' mean GNSS step (a fresh run)."""
        mode = self.cfg.method.pose_trans_init
        if mode == "auto":
            mode = "gnss" if self.cfg.uses_imu and self.cfg.method.velocity_source == "gnss" else "none"
        if mode == "none":
            return
        step = mean_gnss_step(self.train_set)
        if step is None:
            raise TrainingError(
                "method.pose_trans_init 'gnss' needs a GNSS speed (/gnss/velocity) in the training bags; "
                "set it to 'none'"
            )
        self.model.pose_net.init_translation(step.to(self.info.device))
        self.pose_trans_init = [float(x) for x in step]
        if self.info.is_main and not self.req.quiet:
            print(f"pose net translation head starts at the mean GNSS step {np.round(step.numpy(), 3).tolist()} m")

    def _open_datasets(self) -> tuple[Dataset[Sample], Dataset[Sample] | None]:
        cfg, h, w = self.cfg, self.cfg.model.height, self.cfg.model.width
        show = self.info.is_main and not self.req.quiet
        # Ground truth is read from the training bags only for the oracle upper bound (issue #18).
        oracle = cfg.uses_imu and cfg.method.velocity_source == "oracle"
        base = open_bag_dataset(
            self.req.bags, h, w, cfg.data.time_offset_ns, cfg.data.max_imu_gap_s, topics=cfg.data.topics,
            with_gt=oracle, frame_stride=cfg.data.frame_stride,
        )
        if cfg.uses_imu and cfg.method.velocity_source == "gnss":
            missing = getattr(base, "bags_without_gnss", [])
            if missing:
                raise TrainingError(
                    f"velocity_source 'gnss' needs a GNSS velocity topic ({DEFAULT_TOPICS.gnss_velocity}, "
                    f"geometry_msgs/TwistWithCovarianceStamped) in every bag; missing in {', '.join(missing)}. "
                    "Record one, or train with method.velocity_source: imu (no speed sensor)"
                )
        train: Dataset[Sample] = (
            CachedDataset(base, drop_gt_depth=True, desc="caching training samples", show_progress=show)
            if cfg.data.cache_in_memory
            else base
        )
        val: Dataset[Sample] | None = None
        if self.req.val_bags:
            vbase = open_bag_dataset(
                self.req.val_bags, h, w, cfg.data.time_offset_ns, cfg.data.max_imu_gap_s, topics=cfg.data.topics
            )
            val = CachedDataset(
                vbase, desc="caching validation samples", show_progress=show, limit=cfg.run.val_max_samples * 4
            )
        return train, val

    def _load_resume(self) -> None:
        ckpt = read_checkpoint(self.ckpt_path, map_location=self.info.device)
        try:
            saved = ModelConfig.from_dict(ckpt["model_config"])
        except NetError:
            saved = None
        # the calibrations a warm start took from its checkpoint (:meth:`_warm_start`) are the run's own
        own = None if saved is None else dataclasses.replace(self.model.cfg, pose_cov_scale=saved.pose_cov_scale,
                                                              depth_scale=saved.depth_scale)
        if saved is None or saved != own:
            raise TrainingError(
                f"--resume: {self.ckpt_path} holds a different model config than {self.run_dir}'s config; "
                "resume with the same --config"
            )
        self.model.cfg = own
        self.model.load_state_dict(ckpt["model_state"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        if self.scaler is not None and ckpt.get("scaler"):
            self.scaler.load_state_dict(ckpt["scaler"])
        self.step = int(ckpt["meta"]["step"])
        self.pose_trans_init = ckpt["meta"].get("pose_trans_init")
        self._align_state = ckpt.get("alignment_table")
        set_rng_state(ckpt["rng"])
        self._wall_before = float(ckpt["meta"].get("wall_time_s", 0.0))

    def _warm_start(self, path: Path) -> None:
        """Weights (not optimizer/RNG) from ``path``; the step count continues from it.

        The model config must match except ``pose_trans_gain``: the translation rows of the pose
        head are rescaled by old/new gain, so the warm-started net computes the same function. The
        sensor calibrations (``pose_cov_scale``, ``depth_scale``) are the checkpoint's, whatever the config
        says: they are part of the function a shipped model computes, not of its architecture.
        """
        ckpt = read_checkpoint(path)
        src = ModelConfig.from_dict(ckpt["model_config"])
        own = dataclasses.replace(self.model.cfg, pose_cov_scale=src.pose_cov_scale, depth_scale=src.depth_scale)
        if dataclasses.replace(src, pose_trans_gain=own.pose_trans_gain) != own:
            raise TrainingError(
                f"--init-from {path}: its model config differs from this config's (beyond pose_trans_gain and "
                "the calibrations)"
            )
        self.model.cfg = own
        state = {k: v.float() if v.is_floating_point() else v for k, v in ckpt["model_state"].items()}
        ratio = src.pose_trans_gain / own.pose_trans_gain
        if ratio != 1.0:
            for key in ("pose_net.decoder.conv2.weight", "pose_net.decoder.conv2.bias"):
                state[key] = state[key].clone()
                state[key][3:6] *= ratio
        self.model.load_state_dict(state)
        self.step = int(ckpt["meta"]["step"])

    def _autocast(self) -> AbstractContextManager[Any]:
        p, dev = self.precision, self.info.device.type
        if p == "bf16":
            return torch.autocast(device_type=dev, dtype=torch.bfloat16)
        if p == "fp16" and dev == "cuda":
            return torch.autocast(device_type="cuda", dtype=torch.float16)
        return nullcontext()

    def _to_device(self, batch: Sample, net_images: torch.Tensor) -> tuple[Sample, torch.Tensor]:
        if self.info.device.type != "cuda":
            return batch, net_images
        # pinned host memory makes the copies asynchronous (overlap with the previous step's kernels)
        dev = self.info.device
        return batch.pin_memory().to(dev, non_blocking=True), net_images.pin_memory().to(dev, non_blocking=True)

    # ------------------------------------------------------------------ one step
    def train_step(self, batch: Sample) -> tuple[bool, dict[str, float]]:
        """Forward, loss, backward and (unless non-finite) an Adam step. Returns (stepped, logs)."""
        cfg = self.cfg
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate(cfg, self.step)
        gen = step_generator(cfg.run.seed, self.step, self.info.rank)
        if self.align_table is not None:
            batch = self.align_table.augment(batch)
        batch, net_images = augment(batch, gen, cfg.effective_flip_prob(), cfg.data.color_jitter,
                                    cfg.data.occlusion_prob)
        batch, net_images = self._to_device(batch, net_images)
        if cfg.run.channels_last:
            b, f, c, h, w = net_images.shape
            net_images = net_images.reshape(b * f, c, h, w).contiguous(memory_format=torch.channels_last)
            net_images = net_images.reshape(b, f, c, h, w)
        occluded = occ_mask = None
        if cfg.loss.occlusion_invariance > 0:  # drawn last: the other draws of a step stay as they were
            occluded, occ_mask = paste_patches(net_images[:, 1], gen)
        self.optimizer.zero_grad(set_to_none=True)
        bad = False
        logs: dict[str, float] = {}
        try:
            with self._autocast():
                out = self.forward(net_images, pose_derotation(self.model, batch), occluded)
            out.occ_mask = occ_mask
            loss, logs = compute_losses(self.opts, self.model, batch, out, self.noise)
            bad = not bool(torch.isfinite(loss))
        except EkfError as err:
            warnings.warn(f"step {self.step}: EKF failed ({err}); skipping the step", stacklevel=2)
            bad, loss = True, sum(p.sum() * 0.0 for p in self.model.parameters())  # type: ignore[assignment]
        if bad:
            loss = torch.nan_to_num(loss, nan=0.0, posinf=0.0, neginf=0.0) * 0.0
        if self.scaler is not None:
            self.scaler.scale(loss).backward()
            self.scaler.unscale_(self.optimizer)
        else:
            loss.backward()
        grads = [p.grad for p in self.model.parameters() if p.grad is not None]
        gnorm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])) if grads else None
        bad = bad or (gnorm is not None and not bool(torch.isfinite(gnorm)))
        bad = all_reduce_flag(bad, self.info)
        if bad:
            self.optimizer.zero_grad(set_to_none=True)
            if self.scaler is not None:
                self.scaler.update()
            return False, logs
        if cfg.optim.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.model.parameters(), cfg.optim.grad_clip)
        if self.scaler is not None:
            self.scaler.step(self.optimizer)
            self.scaler.update()
        else:
            self.optimizer.step()
        return True, logs

    # ------------------------------------------------------------------ checkpoints
    def meta(self, wall: float) -> dict[str, Any]:
        """Plain metadata stored in checkpoints and run.json."""
        return {
            "step": self.step,
            "max_steps": self.cfg.optim.max_steps,
            "wall_time_s": wall,
            "world_size": self.info.world_size,
            "device": str(self.info.device.type),
            "bags": list(self.req.bags),
            "val_bags": list(self.req.val_bags),
            "command": self.req.command,
            "torch": str(torch.__version__),
            "input_size": [self.cfg.model.height, self.cfg.model.width],
            "pose_trans_init": self.pose_trans_init,
        }

    def save(self, wall: float) -> None:
        """Atomic ``checkpoints/last.pt`` with everything ``--resume`` needs (rank 0 only)."""
        if not self.info.is_main:
            return
        resume_state = {
            "optimizer": self.optimizer.state_dict(),
            "scheduler": {
                "kind": "step_decay",
                "decay_at": self.cfg.optim.decay_at,
                "decay_factor": self.cfg.optim.decay_factor,
                "last_step": self.step,
            },
            "rng": rng_state(),
            "sampler": {
                "epoch": self.batches.position(self.step)[0],
                "offset": self.batches.position(self.step)[1],
                "seed": self.cfg.run.seed,
            },
            "scaler": self.scaler.state_dict() if self.scaler is not None else {},
        }
        if self.align_table is not None:
            resume_state["alignment_table"] = self.align_table.state_dict()
        save_checkpoint(self.ckpt_path, self.model, self.cfg.to_dict(), self.meta(wall), resume_state)

    # ------------------------------------------------------------------ the loop
    def run(self) -> dict[str, Any]:
        """Train until ``optim.max_steps``; returns the summary written to ``run.json``."""
        cfg, info = self.cfg, self.info
        main = info.is_main
        logger = RunLogger(self.run_dir, self.step if self.req.resume else None) if main else None
        if main:
            save_config(cfg, self.run_dir / "config.yaml")
        wall0 = time.time() - getattr(self, "_wall_before", 0.0)
        bar = tqdm(
            total=cfg.optim.max_steps,
            initial=self.step,
            disable=not main or self.req.quiet,
            desc="train",
            dynamic_ncols=True,
            mininterval=1.0 if sys.stderr.isatty() else 30.0,
        )
        acc: dict[str, list[float]] = {}
        skipped_in_a_row = skipped_total = 0
        t_log = time.time()
        steps_since_log = 0
        last_val: dict[str, float] = {}
        it = self.batches.iterate(self.step)
        self.model.train()
        try:
            while self.step < cfg.optim.max_steps:
                self._maybe_refresh_alignment(acc)
                epoch, batch = next(it)
                stepped, logs = self.train_step(batch)
                if not stepped:
                    skipped_in_a_row += 1
                    skipped_total += 1
                    if main:
                        warnings.warn(f"step {self.step}: non-finite loss or gradient; step skipped", stacklevel=1)
                    if skipped_in_a_row >= cfg.run.max_nonfinite_in_a_row:
                        raise TrainingError(
                            f"{skipped_in_a_row} non-finite losses in a row at step {self.step}: training diverged; "
                            "lower optim.lr, use run.precision fp32, or check the bags with `dynadepth inspect`"
                        )
                else:
                    skipped_in_a_row = 0
                    for k, v in logs.items():
                        acc.setdefault(k, []).append(v)
                self.step += 1
                steps_since_log += 1
                bar.update(1)
                if "loss" in logs:
                    bar.set_postfix(loss=f"{logs['loss']:.4f}", refresh=False)
                do_val = self.val_due()
                if do_val:
                    last_val = self.validate()
                if (
                    main
                    and logger is not None
                    and (self.step % cfg.run.log_every == 0 or do_val or self.step == cfg.optim.max_steps)
                ):
                    dt = time.time() - t_log
                    row: dict[str, float] = {k: float(np.mean(v)) for k, v in acc.items()}
                    row.update(
                        {
                            "epoch": float(epoch),
                            "lr": learning_rate(cfg, self.step - 1),
                            "sec_per_step": dt / max(1, steps_since_log),
                            "samples_per_s": steps_since_log * cfg.optim.batch_size * info.world_size / max(dt, 1e-9),
                            "nonfinite_skipped": float(skipped_total),
                        }
                    )
                    if do_val:
                        row.update(last_val)
                    logger.log(self.step, row)
                    acc, t_log, steps_since_log = {}, time.time(), 0
                if self.step % cfg.run.checkpoint_every == 0 or self.step == cfg.optim.max_steps:
                    self.save(time.time() - wall0)
            barrier(info)
        finally:
            bar.close()
            if logger is not None:
                logger.close()
        wall = time.time() - wall0
        summary = {
            **self.meta(wall),
            **{k: v for k, v in last_val.items()},
            "nonfinite_skipped": skipped_total,
            "config": cfg.to_dict(),
        }
        if main:
            save_checkpoint(self.run_dir / "model.pt", self.model, cfg.to_dict(), self.meta(wall))
            write_text_atomic(self.run_dir / "run.json", json.dumps(summary, indent=2, default=str))
        shutdown(info)
        return summary

    def _maybe_refresh_alignment(self, acc: dict[str, list[float]]) -> None:
        """``imu`` source: rebuild the alignment table at ``align_start`` and every ``align_refresh_every``."""
        m = self.cfg.method
        if self.align_table is None or self.step < m.align_start:
            return
        if (self.step - m.align_start) % m.align_refresh_every != 0:
            return
        stats = self.align_table.refresh(self.model, self.train_set).summary()
        if self.info.is_main:
            LOG.info("step %d: alignment table %s", self.step, stats)
        acc.setdefault("align_windows_good", []).append(float(stats["good"]))
        acc.setdefault("align_scale_median", []).append(float(stats["scale_median"]))
        acc.setdefault("align_frames_covered", []).append(
            float(stats["frames_covered"]) / max(1.0, float(stats["frames_total"]))
        )
        if self.align_table.axis_gains:
            for axis, gain in zip("xyz", stats["gains"]):
                acc.setdefault(f"align_gain_{axis}", []).append(float(gain))

    def val_due(self) -> bool:
        """Validate every ``run.val_every`` steps and at the end (if there is a validation set)."""
        if self.val_set is None or self.cfg.run.val_every <= 0:
            return False
        return self.step % self.cfg.run.val_every == 0 or self.step == self.cfg.optim.max_steps

    def validate(self) -> dict[str, float]:
        """Metric AbsRel and scale ratio on the validation bags (rank 0; others get NaNs)."""
        if not self.info.is_main or self.val_set is None:
            return {}
        res = validate_depth(self.model, self.val_set, self.info.device, self.cfg.run.val_max_samples)
        saturated = saturation_message(self.step, res.get("val_depth_at_max", math.nan), self.model.cfg.max_depth)
        if saturated is not None:  # also in quiet mode: the one sign of a dead run before its end
            warnings.warn(saturated, stacklevel=2)
        if not math.isnan(res["val_abs_rel"]) and not self.req.quiet:
            tqdm.write(
                f"step {self.step}: val abs_rel {res['val_abs_rel']:.4f}, scale "
                f"{res['val_scale_mean']:.3f} +- {res['val_scale_std']:.3f}"
            )
        return res


def train(cfg: TrainConfig, req: TrainRequest) -> dict[str, Any]:
    """Build a :class:`Trainer` and run it."""
    return Trainer(cfg, req).run()
