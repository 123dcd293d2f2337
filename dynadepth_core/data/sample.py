"""The training record: one triplet (frames k-1, k, k+1) with its two IMU intervals, or a batch of them.

:class:`~dynadepth_core.data.dataset.BagDataset` returns a :class:`Sample` of unbatched tensors;
:func:`collate` stacks samples into a ``Sample`` whose every tensor has a leading batch dimension B
(the shapes below are per sample: prepend ``B`` in a batch). ``F`` is the dataset's float dtype
(default float32); images are always float32.

What a consumer may read is split by who may read it:

* sensors (everything a robot has): images, intrinsics, the rig, the IMU intervals
  (:class:`ImuIntervalBatch`) and the optional GNSS speed (:class:`GnssSpeed`);
* :class:`GroundTruth` (optional): simulator / dataset truth, read only by validation, evaluation
  and the explicitly labelled oracle rows (DESIGN.md section 2) -- never by a shipped model's
  training signal, never at run time;
* :class:`VgPrior` on an interval (optional): the v/g prior the training's alignment table attaches
  (``velocity_source: imu``, :mod:`dynadepth_core.training.alignment_table`).

A ``DataLoader`` over a ``BagDataset`` needs ``collate_fn=collate`` (torch's default collate does
not know these records). The records are frozen (derive a changed one with ``dataclasses.replace``)
and compare by identity (``eq=False``: a tensor has no single truth value).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import torch

from dynadepth_core.data.errors import DatasetError
from dynadepth_core.imu.preintegration import Preintegration
from dynadepth_core.imu.types import ImuInterval

Which = Literal["prev", "next"]
"""An interval of the triplet: ``prev`` is [k-1, k], ``next`` is [k, k+1]."""

R = TypeVar("R")


@dataclass(frozen=True, eq=False)
class VgPrior:
    """Velocity and gravity at an interval's start, in its first camera frame, with covariances.

    v (3,) [m/s]; g (3,) [m/s^2] (pointing up, DESIGN.md section 4); cov_v, cov_g (3, 3);
    valid () bool: False where the source has no value (no GNSS epoch, no good alignment window).
    """

    v: torch.Tensor
    g: torch.Tensor
    cov_v: torch.Tensor
    cov_g: torch.Tensor
    valid: torch.Tensor


@dataclass(frozen=True, eq=False)
class ImuIntervalBatch:
    """One frame interval [t0, t1]: its IMU samples and their cached preintegration (paper Sec. 3.2.1).

    stamps_ns (N,) int64 [ns, IMU clock; the ends interpolated at the frame stamps + time offset];
    gyro (N, 3) F [rad/s]; accel (N, 3) F [m/s^2] specific force in ``b``; mask (N,) bool, False on
    the padding (which repeats the last sample). Preintegration over the interval (biases zero):
    delta_R (3, 3) F ``R_{b0 b1}``; alpha (3,) F [m]; beta (3,) F [m/s]; dt () F [s];
    cov (9, 9) F of ``[dphi, dalpha, dbeta]``. align: the interval's v/g prior from visual-inertial
    alignment (attached during training with ``velocity_source: imu``), else None.
    """

    stamps_ns: torch.Tensor
    gyro: torch.Tensor
    accel: torch.Tensor
    mask: torch.Tensor
    delta_R: torch.Tensor
    alpha: torch.Tensor
    beta: torch.Tensor
    dt: torch.Tensor
    cov: torch.Tensor
    align: VgPrior | None = None

    def imu(self) -> ImuInterval:
        """The raw samples as an :class:`ImuInterval` (what the EKF propagates)."""
        return ImuInterval(self.stamps_ns, self.gyro, self.accel, self.mask)

    def preintegration(self) -> Preintegration:
        """The cached preintegration as a :class:`Preintegration` for the IMU-only motion (paper Eq. 4-5).

        Only the deltas and the covariance are cached: the bias Jacobians are zero and the biases
        zero, so :meth:`Preintegration.corrected` must not be used on it.
        """
        z33 = torch.zeros_like(self.delta_R)
        z3 = torch.zeros_like(self.alpha)
        return Preintegration(self.delta_R, self.alpha, self.beta, self.dt, self.cov, z33, z33, z33, z33, z33, z3, z3)

    def padded(self, n: int) -> ImuIntervalBatch:
        """The interval of one sample with its IMU samples padded to ``n``: last sample repeated, mask False."""
        pad = n - self.stamps_ns.shape[0]
        if pad <= 0:
            return self

        def grow(x: torch.Tensor, fill: torch.Tensor) -> torch.Tensor:
            return torch.cat([x, fill.expand(pad, *x.shape[1:])], dim=0)

        return dataclasses.replace(
            self,
            stamps_ns=grow(self.stamps_ns, self.stamps_ns[-1:]),
            gyro=grow(self.gyro, self.gyro[-1:]),
            accel=grow(self.accel, self.accel[-1:]),
            mask=grow(self.mask, torch.zeros_like(self.mask[-1:])),
        )


@dataclass(frozen=True, eq=False)
class GnssSpeed:
    """The GNSS receiver's speed at frames k-1, k, k+1 (``/gnss/velocity`` interpolated to the frame
    stamps on the IMU clock): speed (3,) F [m/s], var (3,) F [(m/s)^2]; NaN where the bag has none or
    no epoch lies within 0.5 s."""

    speed: torch.Tensor
    var: torch.Tensor


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Truth of a triplet, for validation, evaluation and the oracle rows only (module docstring).

    depth (1, H, W) float32 [m] of frame k, NaN invalid (nearest-neighbour resized); None when the
    bags have none or a cache dropped it. From ``/ground_truth/odom`` (None when the bags have none):
    T_ck_ckm1, T_ck_ck1 (4, 4) F the motions to k-1 and k+1 (``x_ck = T_ck_ckm1 @ x_ckm1``);
    v_ck (3,) F [m/s] and g_ck (3,) F [m/s^2] in c_k; NaN where a bag of the set has no odometry.
    """

    depth: torch.Tensor | None = None
    T_ck_ckm1: torch.Tensor | None = None
    T_ck_ck1: torch.Tensor | None = None
    v_ck: torch.Tensor | None = None
    g_ck: torch.Tensor | None = None


@dataclass(frozen=True, eq=False)
class Sample:
    """A training triplet, or a batch of them (module docstring).

    images (3, 3, H, W) float32 in [0, 1], frames k-1, k, k+1 (uint8 inside ``CachedDataset``);
    K (3, 3) F at (H, W); T_cb (4, 4) F IMU -> camera; fwd_c (3,) F the vehicle's forward axis
    (``base_link`` x) in camera axes (the IMU's x when the rig has no ``base_link``);
    stamps_ns (3,) int64 camera header stamps [ns, camera clock]; frame_index (3,) int64 (k-1, k, k+1
    in the bag); bag_index () int64; prev / next: the intervals [k-1, k] and [k, k+1];
    gnss: GNSS speed (always set by ``BagDataset``, NaN where unknown); gt: ground truth or None.
    """

    images: torch.Tensor
    K: torch.Tensor
    T_cb: torch.Tensor
    fwd_c: torch.Tensor
    stamps_ns: torch.Tensor
    frame_index: torch.Tensor
    bag_index: torch.Tensor
    prev: ImuIntervalBatch
    next: ImuIntervalBatch
    gnss: GnssSpeed | None = None
    gt: GroundTruth | None = None

    def interval(self, which: Which) -> ImuIntervalBatch:
        """``prev`` ([k-1, k]) or ``next`` ([k, k+1])."""
        if which == "prev":
            return self.prev
        if which == "next":
            return self.next
        raise DatasetError(f"interval {which!r}: use 'prev' ([k-1, k]) or 'next' ([k, k+1])")

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None, non_blocking: bool = False
    ) -> Sample:
        """Every tensor on ``device``; ``dtype`` converts the floating-point ones (stamps, masks stay)."""

        def move(x: torch.Tensor) -> torch.Tensor:
            cast = dtype if dtype is not None and x.is_floating_point() else None
            return x.to(device=device, dtype=cast, non_blocking=non_blocking)

        return map_tensors(self, move)

    def pin_memory(self) -> Sample:
        """Every tensor in page-locked memory (asynchronous host-to-GPU copies; DataLoader's ``pin_memory``)."""
        return map_tensors(self, torch.Tensor.pin_memory)


def map_tensors(record: R, fn: Callable[[torch.Tensor], torch.Tensor]) -> R:
    """A copy of ``record`` (one of this module's records) with ``fn`` applied to each of its tensors."""
    if isinstance(record, torch.Tensor):
        return fn(record)  # type: ignore[return-value]
    if record is None:
        return record
    changes = {f.name: map_tensors(getattr(record, f.name), fn) for f in dataclasses.fields(record)}  # type: ignore[arg-type]
    return dataclasses.replace(record, **changes)  # type: ignore[type-var]


def collate(samples: Sequence[Sample]) -> Sample:
    """Stack samples along a new batch dimension 0 (a ``DataLoader``'s ``collate_fn``).

    IMU intervals of different lengths are padded to the longest with their last sample (mask
    False, so they integrate to nothing). Optional parts must be present in all samples or none.
    """
    if not samples:
        raise DatasetError("collate needs at least one sample")
    return _stack(list(samples), "sample")  # type: ignore[no-any-return]


def _stack(items: list[Any], name: str) -> Any:
    first = items[0]
    if first is None or any(x is None for x in items):
        if any(x is not None for x in items):
            raise DatasetError(f"cannot collate samples with and without {name}: use one dataset configuration")
        return None
    if isinstance(first, torch.Tensor):
        return torch.stack(items)
    if isinstance(first, ImuIntervalBatch):
        n = max(x.stamps_ns.shape[0] for x in items)
        items = [x.padded(n) for x in items]
    return type(first)(**{f.name: _stack([getattr(x, f.name) for x in items], f"{name}.{f.name}")
                          for f in dataclasses.fields(first)})
