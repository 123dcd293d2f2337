"""Training data plumbing: bag datasets, an in-memory cache, resumable batching, augmentation.

* :class:`CachedDataset` decodes every sample once (images stored as uint8) so epochs on small
  synthetic sets cost nothing but the networks.
* :class:`ResumableBatches` draws batches from a :class:`~torch.utils.data.DistributedSampler`
  (also for one process), so the order is a pure function of (seed, epoch, rank): resuming at step
  n skips exactly the batches already seen.
* :func:`augment` applies colour jitter to the network inputs only (losses see the original
  images, as monodepth2) and horizontal flips. Flips are only allowed without IMU terms: a flipped
  image sequence needs a mirrored IMU motion ``M T M`` with ``M = diag(-1, 1, 1)`` (negated lateral
  translation and yaw/roll, see :func:`mirror_motion`), which the raw IMU samples fed to the EKF
  cannot be given consistently, so the trainer sets the flip probability to 0 then
  (DESIGN.md section 6, pitfall 3).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset, DistributedSampler
from tqdm import tqdm

from dynadepth_core.training.errors import TrainingError

IMU_KEYS = ("stamps_ns", "gyro", "accel", "mask")


LOG = logging.getLogger("dynadepth.train")

def open_bag_dataset(
    bags: Sequence[str | Path],
    height: int,
    width: int,
    time_offset_ns: int | None = None,
    max_imu_gap_s: float = 0.05,
    with_gt: bool = True,
    topics: str | None = None,
) -> Dataset:
    """A ``BagDataset`` over ``bags`` at the model's input size (imported lazily).

    ``topics``: a topic mapping (``config/mappings`` preset name or YAML path) for bags made by other
    tools; None = detected from the first bag's topics (the project's schema when it matches).
    """
    from dynadepth_core.data.bag_reader import BagReader
    from dynadepth_core.data.dataset import BagDataset
    from dynadepth_core.data.schema import DEFAULT_FRAMES, DEFAULT_TOPICS
    from dynadepth_core.data.topic_mapping import resolve_topics

    for b in bags:
        if not Path(b).exists():
            raise TrainingError(
                f"bag {b} does not exist; create one with `dynadepth synth --out DIR` or pass the right path"
            )
    with BagReader(bags[0]) as reader:
        bag_topics, mapping = resolve_topics(DEFAULT_TOPICS, topics, reader.topics())
    if mapping is not None and (warning := mapping.low_rate_warning()) is not None:
        LOG.warning(warning)
    ds = BagDataset(
        [str(b) for b in bags],
        height,
        width,
        topics=bag_topics,
        frames=mapping.frames if mapping is not None else DEFAULT_FRAMES,
        time_offset_ns=time_offset_ns,
        max_imu_gap_s=max_imu_gap_s,
        with_gt=with_gt,
    )
    if len(ds) == 0:
        raise TrainingError(f"no usable training samples in {list(map(str, bags))} (see `dynadepth inspect`)")
    return ds


class CachedDataset(Dataset):
    """Materialise ``base`` once: images as uint8, ``drop`` keys removed, the rest as is."""

    def __init__(
        self,
        base: Dataset,
        drop: Sequence[str] = (),
        desc: str = "caching samples",
        show_progress: bool = True,
        limit: int | None = None,
    ) -> None:
        n = len(base)  # type: ignore[arg-type]
        if limit is not None:
            n = min(n, limit)
        self.items: list[dict[str, torch.Tensor]] = []
        for i in tqdm(range(n), desc=desc, disable=not show_progress, mininterval=5.0):
            item = {k: v for k, v in base[i].items() if k not in drop}
            img = item["images"]
            item["images"] = (img.clamp(0, 1) * 255.0).round().to(torch.uint8)
            if "gt_depth" in item:
                item["gt_depth"] = item["gt_depth"].half()
            self.items.append(item)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        item = dict(self.items[i])
        item["images"] = item["images"].float() / 255.0
        if "gt_depth" in item:
            item["gt_depth"] = item["gt_depth"].float()
        return item


def collate(samples: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
    """Stack samples; IMU intervals of different lengths are padded with their last sample (mask False)."""
    out: dict[str, torch.Tensor] = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        if not isinstance(values[0], torch.Tensor):
            continue
        if key.startswith(("imu_prev_", "imu_next_")):
            n = max(v.shape[0] for v in values)
            padded = []
            for v in values:
                if v.shape[0] < n:
                    fill = torch.zeros_like(v[-1:]) if key.endswith("_mask") else v[-1:]
                    v = torch.cat([v, fill.expand(n - v.shape[0], *v.shape[1:])], dim=0)
                padded.append(v)
            values = padded
        out[key] = torch.stack(values)
    return out


class ResumableBatches:
    """Deterministic per-rank batches: epoch e uses ``DistributedSampler(seed).set_epoch(e)``."""

    def __init__(self, dataset: Dataset, batch_size: int, seed: int, rank: int = 0, world_size: int = 1) -> None:
        self.dataset = dataset
        self.batch_size = batch_size
        self.sampler: DistributedSampler[int] = DistributedSampler(
            dataset, num_replicas=world_size, rank=rank, shuffle=True, seed=seed, drop_last=True
        )
        self.steps_per_epoch = len(self.sampler) // batch_size
        if self.steps_per_epoch < 1:
            raise TrainingError(
                f"only {len(dataset)} samples for batch size {batch_size} x {world_size} processes; "  # type: ignore[arg-type]
                "add bags or lower optim.batch_size"
            )

    def position(self, step: int) -> tuple[int, int]:
        """(epoch, batch index inside the epoch) of global step ``step``."""
        return divmod(step, self.steps_per_epoch)

    def iterate(self, start_step: int) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
        """Yield (epoch, batch) forever, starting at ``start_step``."""
        epoch, offset = self.position(start_step)
        while True:
            self.sampler.set_epoch(epoch)
            idx = list(self.sampler)
            for b in range(offset, self.steps_per_epoch):
                chunk = idx[b * self.batch_size : (b + 1) * self.batch_size]
                yield epoch, collate([self.dataset[i] for i in chunk])
            epoch, offset = epoch + 1, 0


def mirror_motion(T_a_b: torch.Tensor) -> torch.Tensor:
    """The motion seen by horizontally flipped images: ``M T M`` with ``M = diag(-1, 1, 1, 1)``.

    Negates the lateral translation (x) and the rotation components about y and z (yaw and roll
    in the camera frame), keeps pitch and the other translations. (..., 4, 4) -> (..., 4, 4).
    """
    M = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=T_a_b.dtype, device=T_a_b.device))
    return M @ T_a_b @ M


def flip_batch(batch: dict[str, torch.Tensor], flip: torch.Tensor) -> dict[str, torch.Tensor]:
    """Flip the samples where ``flip (B,)`` is True: images, GT depth, principal point, GT motions."""
    if not bool(flip.any()):
        return batch
    out = dict(batch)
    f5 = flip.view(-1, 1, 1, 1, 1)
    out["images"] = torch.where(f5, batch["images"].flip(-1), batch["images"])
    width = batch["images"].shape[-1]
    K = batch["K"].clone()
    K[flip, 0, 2] = (width - 1) - K[flip, 0, 2]
    out["K"] = K
    if "gt_depth" in batch:
        out["gt_depth"] = torch.where(flip.view(-1, 1, 1, 1), batch["gt_depth"].flip(-1), batch["gt_depth"])
    for key in ("gt_T_ck_ckm1", "gt_T_ck_ck1"):
        if key in batch:
            out[key] = torch.where(flip.view(-1, 1, 1), mirror_motion(batch[key]), batch[key])
    return out


def color_jitter(images: torch.Tensor, gen: torch.Generator, strength: float = 0.2) -> torch.Tensor:
    """Brightness, contrast and saturation jitter, the same for the three frames of a sample.

    images (B, 3, 3, H, W) in [0, 1] -> same shape.
    """
    b = images.shape[0]
    u = torch.rand(b, 3, generator=gen) * 2 * strength + (1 - strength)
    bright = u[:, 0].view(b, 1, 1, 1, 1)
    contrast = u[:, 1].view(b, 1, 1, 1, 1)
    sat = u[:, 2].view(b, 1, 1, 1, 1)
    x = images * bright
    mean = x.mean(dim=(2, 3, 4), keepdim=True)
    x = (x - mean) * contrast + mean
    gray = 0.299 * x[:, :, 0:1] + 0.587 * x[:, :, 1:2] + 0.114 * x[:, :, 2:3]
    x = (x - gray) * sat + gray
    return x.clamp(0.0, 1.0)


def augment(
    batch: dict[str, torch.Tensor], gen: torch.Generator, flip_prob: float, jitter: bool
) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """-> (batch for the losses, maybe flipped; network input images (B,3,3,H,W), also jittered)."""
    b = batch["images"].shape[0]
    flip = torch.rand(b, generator=gen) < flip_prob if flip_prob > 0 else torch.zeros(b, dtype=torch.bool)
    batch = flip_batch(batch, flip)
    net_images = color_jitter(batch["images"], gen) if jitter else batch["images"]
    return batch, net_images
