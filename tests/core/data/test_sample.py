"""The typed training record: collate pads and stacks, .to() moves and casts, optional parts stay consistent."""

from __future__ import annotations

import pytest
import torch

from dynadepth_core.data.errors import DatasetError
from dynadepth_core.data.sample import GnssSpeed, GroundTruth, ImuIntervalBatch, Sample, VgPrior, collate


def _interval(n: int, seed: int) -> ImuIntervalBatch:
    g = torch.Generator().manual_seed(seed)
    return ImuIntervalBatch(
        stamps_ns=1_000_000 * torch.arange(n, dtype=torch.int64), gyro=torch.rand(n, 3, generator=g),
        accel=torch.rand(n, 3, generator=g), mask=torch.ones(n, dtype=torch.bool), delta_R=torch.eye(3),
        alpha=torch.rand(3, generator=g), beta=torch.rand(3, generator=g), dt=torch.tensor(0.1),
        cov=torch.eye(9),
    )


def _sample(n_imu: int = 4, seed: int = 0, gt: bool = True) -> Sample:
    return Sample(
        images=torch.rand(3, 3, 4, 6), K=torch.eye(3), T_cb=torch.eye(4), fwd_c=torch.tensor([0.0, 0.0, 1.0]),
        stamps_ns=torch.tensor([0, 100, 200]), frame_index=torch.tensor([seed, seed + 1, seed + 2]),
        bag_index=torch.tensor(0), prev=_interval(n_imu, seed), next=_interval(n_imu, seed + 1),
        gnss=GnssSpeed(torch.full((3,), 10.0), torch.full((3,), 0.01)),
        gt=GroundTruth(depth=torch.rand(1, 4, 6)) if gt else None,
    )


def test_collate_stacks_and_pads_imu_intervals_with_their_last_sample() -> None:
    a, b = _sample(4, 0), _sample(6, 1)
    batch = collate([a, b])
    assert batch.images.shape == (2, 3, 3, 4, 6) and batch.bag_index.shape == (2,) and batch.next.dt.shape == (2,)
    assert batch.gnss is not None and batch.gnss.speed.shape == (2, 3)
    assert batch.gt is not None and batch.gt.depth is not None and batch.gt.T_ck_ck1 is None
    iv = batch.next
    assert iv.gyro.shape == (2, 6, 3) and iv.mask[0].tolist() == [True] * 4 + [False] * 2
    assert torch.equal(iv.gyro[0, 4:], a.next.gyro[-1:].expand(2, 3))  # padding repeats the last sample
    assert torch.equal(iv.stamps_ns[0, 4:], a.next.stamps_ns[-1:].expand(2))
    assert torch.equal(iv.gyro[1], b.next.gyro) and iv.align is None
    assert batch.interval("prev") is batch.prev and batch.interval("next") is batch.next


def test_optional_parts_must_be_in_every_sample_or_none() -> None:
    assert collate([_sample(gt=False), _sample(gt=False)]).gt is None
    with pytest.raises(DatasetError, match=r"with and without sample\.gt"):
        collate([_sample(gt=True), _sample(gt=False)])
    with pytest.raises(DatasetError, match="at least one sample"):
        collate([])
    with pytest.raises(DatasetError, match="use 'prev'"):
        _sample().interval("middle")  # type: ignore[arg-type]


def test_to_casts_floats_only_and_reaches_nested_parts() -> None:
    s = _sample()
    prior = VgPrior(torch.zeros(3), torch.zeros(3), torch.eye(3), torch.eye(3), torch.tensor(True))
    s = Sample(**{**s.__dict__, "next": ImuIntervalBatch(**{**s.next.__dict__, "align": prior})})
    d = s.to("cpu", dtype=torch.float64)
    assert d.images.dtype == d.next.gyro.dtype == d.gt.depth.dtype == d.next.align.v.dtype == torch.float64
    assert d.next.stamps_ns.dtype == torch.int64 and d.next.mask.dtype == torch.bool
    assert d.next.align.valid.dtype == torch.bool and d.bag_index.dtype == torch.int64
    assert torch.equal(d.next.gyro, s.next.gyro.double()) and s.images.dtype == torch.float32  # a copy
    pre = d.next.preintegration()
    assert torch.equal(pre.beta, d.next.beta) and not pre.dR_dbg.any()
