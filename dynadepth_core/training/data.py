"""Training data plumbing: bag datasets, an in-memory cache, resumable batching, augmentation.

Samples and batches are :class:`~dynadepth_core.data.sample.Sample` records (stacked by
:func:`~dynadepth_core.data.sample.collate`).

* :class:`CachedDataset` decodes every sample once (images stored as uint8) so epochs on small
  synthetic sets cost nothing but the networks.
* :class:`ResumableBatches` draws batches from a :class:`~torch.utils.data.DistributedSampler`
  (also for one process), so the order is a pure function of (seed, epoch, rank): resuming at step
  n skips exactly the batches already seen.
* :func:`augment` applies colour jitter to the network inputs only (losses see the original
  images, as monodepth2), optional occluders on the network inputs (:func:`occlude`) and horizontal
  flips. Flips are only allowed without IMU terms: a flipped image sequence needs a mirrored IMU
  motion ``M T M`` with ``M = diag(-1, 1, 1)`` (negated lateral translation and yaw/roll, see
  :func:`mirror_motion`), which the raw IMU samples fed to the EKF cannot be given consistently, so
  the trainer sets the flip probability to 0 then (DESIGN.md section 6, pitfall 3).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import functools
import logging
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset, DistributedSampler
from tqdm import tqdm

from dynadepth_core.data.sample import GroundTruth, Sample, collate
from dynadepth_core.training.errors import TrainingError

__all__ = [
    "CachedDataset",
    "ResumableBatches",
    "augment",
    "collate",
    "color_jitter",
    "flip_batch",
    "keep_heap_for_steps",
    "mirror_motion",
    "occlude",
    "open_bag_dataset",
    "trim_heap",
]

LOG = logging.getLogger("dynadepth.train")


def open_bag_dataset(
    bags: Sequence[str | Path],
    height: int,
    width: int,
    time_offset_ns: int | None = None,
    max_imu_gap_s: float = 0.05,
    with_gt: bool = True,
    topics: str | None = None,
    frame_stride: int = 1,
) -> Dataset[Sample]:
    """A ``BagDataset`` over ``bags`` at the model's input size (imported lazily); ``frame_stride``:
    triplets of every s-th frame (``BagDataset``).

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
        frame_stride=frame_stride,
    )
    if len(ds) == 0:
        raise TrainingError(f"no usable training samples in {list(map(str, bags))} (see `dynadepth inspect`)")
    return ds


_TRIM_EVERY = 32


@functools.cache
def _glibc_call(name: str, argtypes: tuple[Any, ...]) -> Callable[..., int] | None:
    """glibc's ``name`` (returning int) through ctypes, or None where the C library has none (musl, macOS)."""
    try:
        fn = getattr(ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6"), name)
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = list(argtypes), ctypes.c_int
    return fn  # type: ignore[no-any-return]


# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
HEAP_MMAP_THRESHOLD = 32 << 20
"""Blocks up to this size come from the heap, not from fresh ``mmap`` pages (glibc's largest threshold)."""
HEAP_TRIM_THRESHOLD = 1 << 30
HEAP_TOP_PAD = 256 << 20


def keep_heap_for_steps() -> bool:
    """Tune glibc's allocator for a training loop: the activations of a step (tensors of 0.1-30 MB, allocated and
    freed every step) are served from the heap and kept there, instead of glibc's dynamic mmap threshold handing out
    fresh pages that the kernel must fault in and zero each step (17,000-28,000 minor faults a step on the default
    CPU step, 0-640 with it; the step 8-25 % faster in five of six alternating pairs; docs/PERFORMANCE.md,
    twenty-sixth session). The heap then stays at the step's peak; :func:`trim_heap` still returns it on
    request. Process-wide, as the ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` / ``MALLOC_TOP_PAD_``
    environment variables would be; False where the C library is not glibc (nothing is done)."""
    fn = _glibc_call("mallopt", (ctypes.c_int, ctypes.c_int))
    if fn is None:
        return False
    ok = fn(_M_MMAP_THRESHOLD, HEAP_MMAP_THRESHOLD) == 1
    ok = fn(_M_TRIM_THRESHOLD, HEAP_TRIM_THRESHOLD) == 1 and ok
    return fn(_M_TOP_PAD, HEAP_TOP_PAD) == 1 and ok


def trim_heap() -> bool:
    """Return the C heap's free pages to the system (glibc ``malloc_trim(0)``); False where the C
    library has no such call (then nothing is done)."""
    trim = _glibc_call("malloc_trim", (ctypes.c_size_t,))
    if trim is None:
        return False
    trim(0)
    return True


def _as_uint8(images: torch.Tensor) -> torch.Tensor:
    """Images as the cache stores them: uint8 as they are, float in [0, 1] rounded to 0-255."""
    if images.dtype == torch.uint8:
        return images
    return torch.mul(images, 255.0).clamp_(0, 255).round_().to(torch.uint8)


def _cached_gt(gt: GroundTruth | None, drop_gt_depth: bool) -> GroundTruth | None:
    """GT as the cache stores it: depth in float16 (or dropped); None when nothing is left."""
    if gt is None or gt.depth is None:
        return gt
    if not drop_gt_depth:
        return dataclasses.replace(gt, depth=gt.depth.half())
    rest = dataclasses.replace(gt, depth=None)
    return None if all(getattr(rest, f.name) is None for f in dataclasses.fields(rest)) else rest


class CachedDataset(Dataset[Sample]):
    """Materialise ``base`` once: images as uint8, GT depth as float16 (or dropped), the rest as is.

    drop_gt_depth: leave the ground-truth depth out (the training set: only validation reads it).

    A :class:`~dynadepth_core.data.dataset.BagDataset` base hands over its decoded uint8 images as they
    are (``sample(i, uint8_images=True)``); any other base's float images are converted.
    Memory: the float temporaries of a per-sample conversion, freed between the small tensors the
    cache keeps, stayed resident as holes in the glibc heap: 1.1-3.3 MB per 320x96 sample where the
    images take 0.28 MB (up to ~20 GB for the recipe's ~6,100 samples on a 24 GB machine). No float
    copy for bag datasets, and the heap's free pages returned to the system every
    ``_TRIM_EVERY`` samples and at the end, bring it to ~0.3 MB per sample (docs/PERFORMANCE.md,
    ``benchmarks/bench_cache_memory.py``).
    """

    def __init__(
        self,
        base: Dataset[Sample],
        drop_gt_depth: bool = False,
        desc: str = "caching samples",
        show_progress: bool = True,
        limit: int | None = None,
    ) -> None:
        n = len(base)  # type: ignore[arg-type]
        if limit is not None:
            n = min(n, limit)
        self.items: list[Sample] = []
        from dynadepth_core.data.dataset import BagDataset

        bag = base if isinstance(base, BagDataset) else None
        for i in tqdm(range(n), desc=desc, disable=not show_progress, mininterval=5.0):
            item = bag.sample(i, uint8_images=True) if bag is not None else base[i]
            self.items.append(
                dataclasses.replace(item, images=_as_uint8(item.images), gt=_cached_gt(item.gt, drop_gt_depth))
            )
            if i % _TRIM_EVERY == _TRIM_EVERY - 1:
                trim_heap()
        trim_heap()

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> Sample:
        item = self.items[i]
        gt = item.gt
        if gt is not None and gt.depth is not None:
            gt = dataclasses.replace(gt, depth=gt.depth.float())
        return dataclasses.replace(item, images=item.images.float() / 255.0, gt=gt)


class ResumableBatches:
    """Deterministic per-rank batches: epoch e uses ``DistributedSampler(seed).set_epoch(e)``."""

    def __init__(
        self, dataset: Dataset[Sample], batch_size: int, seed: int, rank: int = 0, world_size: int = 1
    ) -> None:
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

    def iterate(self, start_step: int) -> Iterator[tuple[int, Sample]]:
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


def flip_batch(batch: Sample, flip: torch.Tensor) -> Sample:
    """Flip the samples where ``flip (B,)`` is True: images, GT depth, principal point, GT motions.

    The IMU intervals are left as they are (flips are off while IMU terms are on, module docstring).
    """
    if not bool(flip.any()):
        return batch
    images = torch.where(flip.view(-1, 1, 1, 1, 1), batch.images.flip(-1), batch.images)
    width = batch.images.shape[-1]
    K = batch.K.clone()
    K[flip, 0, 2] = (width - 1) - K[flip, 0, 2]
    gt = batch.gt
    if gt is not None:

        def mirrored(T: torch.Tensor | None) -> torch.Tensor | None:
            return None if T is None else torch.where(flip.view(-1, 1, 1), mirror_motion(T), T)

        depth = gt.depth
        if depth is not None:
            depth = torch.where(flip.view(-1, 1, 1, 1), depth.flip(-1), depth)
        gt = dataclasses.replace(gt, depth=depth, T_ck_ckm1=mirrored(gt.T_ck_ckm1), T_ck_ck1=mirrored(gt.T_ck_ck1))
    return dataclasses.replace(batch, images=images, K=K, gt=gt)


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


def occlude(images: torch.Tensor, gen: torch.Generator, prob: float, max_boxes: int = 3,
            size: tuple[float, float] = (0.15, 0.45)) -> torch.Tensor:
    """Occluders pasted on network inputs: each frame of each sample, with probability ``prob`` and on
    its own (an occluder moves, unlike the scene), gets 1..``max_boxes`` rectangles of a flat random
    colour, side ``size`` x the image height (aspect 0.5-2), anywhere in the image.

    images (B, 3, 3, H, W) in [0, 1] -> a new tensor of the same shape. For the network inputs only: the
    losses see the original frames, so the nets learn to predict the scene behind the occluder (the depth
    from its context, the motion from what stays visible) instead of a depth for the occluder. The draw
    depends only on ``gen``."""
    b, f, _, h, w = images.shape
    out = images.clone()
    hit = torch.rand(b, f, generator=gen) < prob
    for i, j in hit.nonzero().tolist():
        n = int(torch.randint(1, max_boxes + 1, (1,), generator=gen))
        u = torch.rand(n, 4, generator=gen)
        for k in range(n):
            side = (size[0] + (size[1] - size[0]) * float(u[k, 0])) * h
            aspect = 2.0 ** (2.0 * float(u[k, 1]) - 1.0)
            bh, bw = max(1, min(h, round(side))), max(1, min(w, round(side * aspect)))
            y0, x0 = int(float(u[k, 2]) * (h - bh + 1)), int(float(u[k, 3]) * (w - bw + 1))
            colour = torch.rand(3, generator=gen, dtype=images.dtype).view(3, 1, 1)
            out[i, j, :, y0:y0 + bh, x0:x0 + bw] = colour
    return out


def paste_patches(images: torch.Tensor, gen: torch.Generator, max_boxes: int = 3,
                  size: tuple[float, float] = (0.15, 0.45)) -> tuple[torch.Tensor, torch.Tensor]:
    """Occluders with real texture for ``loss.occlusion_invariance``: each image of the batch gets 1..``max_boxes``
    rectangles (side ``size`` x the image height, aspect 0.5-2) cut from another image of the batch at a random
    place and pasted at another random place. images (B, 3, H, W) -> (a new tensor of the same shape and memory
    format, mask (B, 1, H, W) float: 1 where pasted). A batch of one pastes from itself. The draw depends only on
    ``gen``."""
    b, _, h, w = images.shape
    out = images.clone()
    mask = torch.zeros(b, 1, h, w, dtype=images.dtype, device=images.device)
    for i in range(b):
        n = int(torch.randint(1, max_boxes + 1, (1,), generator=gen))
        u = torch.rand(n, 6, generator=gen)
        src = (i + 1 + int(torch.randint(0, max(b - 1, 1), (1,), generator=gen))) % b if b > 1 else i
        for k in range(n):
            side = (size[0] + (size[1] - size[0]) * float(u[k, 0])) * h
            aspect = 2.0 ** (2.0 * float(u[k, 1]) - 1.0)
            bh, bw = max(1, min(h, round(side))), max(1, min(w, round(side * aspect)))
            y0, x0 = int(float(u[k, 2]) * (h - bh + 1)), int(float(u[k, 3]) * (w - bw + 1))
            ys, xs = int(float(u[k, 4]) * (h - bh + 1)), int(float(u[k, 5]) * (w - bw + 1))
            out[i, :, y0:y0 + bh, x0:x0 + bw] = images[src, :, ys:ys + bh, xs:xs + bw]
            mask[i, :, y0:y0 + bh, x0:x0 + bw] = 1.0
    return out, mask


def augment(batch: Sample, gen: torch.Generator, flip_prob: float, jitter: bool,
            occlusion_prob: float = 0.0) -> tuple[Sample, torch.Tensor]:
    """-> (batch for the losses, maybe flipped; network input images (B,3,3,H,W), also jittered and,
    with ``occlusion_prob`` > 0, occluded (:func:`occlude`))."""
    b = batch.images.shape[0]
    flip = torch.rand(b, generator=gen) < flip_prob if flip_prob > 0 else torch.zeros(b, dtype=torch.bool)
    batch = flip_batch(batch, flip)
    net_images = color_jitter(batch.images, gen) if jitter else batch.images
    if occlusion_prob > 0:  # drawn after the jitter: configs without it keep their augmentation draws
        net_images = occlude(net_images, gen, occlusion_prob)
    return batch, net_images
