"""BagDataset: sample contract, IMU vs GT motion, IMU-gap rejection, resize, workers, storages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from dynadepth_core.data.dataset import BagDataset
from dynadepth_core.data.errors import DatasetError
from dynadepth_core.data.sample import collate
from dynadepth_core.data.schema import BagTopics
from dynadepth_core.data.toy_bag import ToyBagSpec, toy_image, toy_K, write_toy_bag
from dynadepth_core.geometry.so3 import so3_log
from dynadepth_core.imu.motion import camera_centric_motion

SPEC = ToyBagSpec(frames=8, width=64, height=32)


@pytest.fixture(scope="module")
def toy_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_toy_bag(tmp_path_factory.mktemp("ds") / "bag", SPEC)


def test_sample_contract(toy_bag: Path) -> None:
    ds = BagDataset(toy_bag, 32, 64)
    assert len(ds) == 6 and ds.rejected == [] and ds.pad_to == 17
    s = ds[2]
    assert s.images.shape == (3, 3, 32, 64) and s.images.dtype == torch.float32
    # frames k-1, k, k+1 = 2, 3, 4, decoded exactly
    for j, k in enumerate((2, 3, 4)):
        want = torch.from_numpy(toy_image(SPEC, k)).permute(2, 0, 1).float() / 255
        assert torch.equal(s.images[j], want)
    assert s.stamps_ns.tolist() == [SPEC.t0_ns + k * 100_000_000 for k in (2, 3, 4)]
    assert s.frame_index.tolist() == [2, 3, 4] and int(s.bag_index) == 0
    for side in ("prev", "next"):
        iv = s.interval(side)  # type: ignore[arg-type]
        assert iv.stamps_ns.shape == (17,) and iv.gyro.shape == (17, 3) and iv.accel.shape == (17, 3)
        assert int(iv.mask.sum()) == 12  # 10 samples inside + 2 interpolated ends
        stamps = iv.stamps_ns[iv.mask]
        assert int(stamps[-1] - stamps[0]) == 100_000_000
        assert iv.delta_R.shape == (3, 3) and iv.cov.shape == (9, 9) and iv.align is None
        assert float(iv.dt) == pytest.approx(0.1)
    assert int(s.prev.stamps_ns[0]) == s.stamps_ns[0] and int(s.next.stamps_ns[0]) == s.stamps_ns[1]
    assert torch.allclose(s.K, torch.from_numpy(toy_K(64, 32)).float())
    assert s.gt is not None and s.gt.depth is not None and s.gt.g_ck is not None
    assert s.gt.depth.shape == (1, 32, 64) and torch.isnan(s.gt.depth[0, :10]).all()
    assert s.gnss is not None and s.gnss.speed.shape == (3,)
    assert torch.allclose(s.gnss.speed, torch.full((3,), 10.0), atol=1e-3)
    assert torch.allclose(s.gnss.var, torch.full((3,), 0.0025))
    assert torch.allclose(s.gt.g_ck.norm(), torch.tensor(9.80665))
    assert BagDataset(toy_bag, 32, 64, with_gt=False)[2].gt is None  # training bags: no ground truth


def test_imu_integration_reproduces_gt_motion(toy_bag: Path) -> None:
    ds = BagDataset(toy_bag, 32, 64, dtype=torch.float64)
    s = ds[3]
    assert s.gt is not None and s.gt.v_ck is not None and s.gt.g_ck is not None and s.gt.T_ck_ck1 is not None
    t_ck_ck1 = camera_centric_motion(s.next.preintegration(), s.T_cb, s.gt.v_ck, s.gt.g_ck)
    gt = s.gt.T_ck_ck1
    assert float((t_ck_ck1[:3, 3] - gt[:3, 3]).norm()) < 1e-4  # metres (0.1 mm)
    rot_err = so3_log(t_ck_ck1[:3, :3].T @ gt[:3, :3]).norm()
    assert float(rot_err) < np.deg2rad(0.001)
    # 1 m forward at 10 m/s, yaw 0.03 rad: in the optical frame the motion is along +z
    assert gt[2, 3] == pytest.approx(0.9995, abs=1e-3)
    # the backward motion is the inverse of the forward one from the previous sample
    prev = ds[2].gt.T_ck_ck1
    assert torch.allclose(s.gt.T_ck_ckm1 @ prev, torch.eye(4, dtype=torch.float64), atol=1e-9)


def test_imu_gap_rejects_exactly_the_affected_triplets(tmp_path: Path) -> None:
    spec = ToyBagSpec(frames=20, width=32, height=16, gap_start_s=0.62, gap_s=0.5, with_gt=False)
    ds = BagDataset(write_toy_bag(tmp_path / "gap", spec), 16, 32)
    # IMU samples at n/100 - 0.005 s; the gap removes 0.625 .. 1.115, so the samples around it are
    # 0.615 and 1.125 s (a 0.51 s gap). Interval [k, k+1] spans it when t_k < 1.125 and t_k+1 > 0.615:
    # k = 6..11. A triplet (k-1, k, k+1) needs both [k-1, k] and [k, k+1]: k = 6..12 are lost.
    assert [r.k for r in ds.rejected] == list(range(6, 12))
    assert {r.kind for r in ds.rejected} == {"IMU gap"}
    assert all("0.510 s without IMU" in r.detail for r in ds.rejected)
    assert [k for _, k, _ in ds.rejected_triplets] == list(range(6, 13))
    assert len(ds) == 18 - 7
    assert sorted(ds.sample_info(i)[1] for i in range(len(ds))) == [1, 2, 3, 4, 5, 13, 14, 15, 16, 17, 18]
    assert ds.rejection_counts() == {"IMU gap": 6}
    assert ds.rejection_summary() == "rejected 6 intervals (6 x IMU gap), 7 triplets"
    assert (ds[0].gt is None or ds[0].gt.depth is None) and torch.isfinite(ds[0].gnss.speed).all()
    # a generous threshold still rejects the intervals with no sample inside ...
    loose = BagDataset(tmp_path / "gap", 16, 32, max_imu_gap_s=0.6)
    # ([0.6, 0.7] keeps 2 samples < the default minimum 4 = half of the 9 expected)
    assert [r.k for r in loose.rejected] == [6, 7, 8, 9, 10]
    assert loose.rejection_counts() == {"too few IMU samples": 5}
    # ... and with no minimum the interpolation bridges the gap everywhere
    assert len(BagDataset(tmp_path / "gap", 16, 32, max_imu_gap_s=0.6, min_imu_samples=0)) == 18


def test_resize_scales_intrinsics_and_keeps_depth_nan(toy_bag: Path) -> None:
    ds = BagDataset(toy_bag, 16, 32)
    s = ds[0]
    K = toy_K(64, 32)
    assert s.images.shape == (3, 3, 16, 32)
    # half size: f halves, pixel centres map (c + 0.5) / 2 - 0.5
    assert torch.allclose(s.K, torch.tensor([[K[0, 0] / 2, 0, (K[0, 2] + 0.5) / 2 - 0.5],
                                                [0, K[1, 1] / 2, (K[1, 2] + 0.5) / 2 - 0.5], [0, 0, 1]]).float())
    d = s.gt.depth[0]
    assert torch.isnan(d[:5]).all() and not torch.isnan(d[6:]).any()


@pytest.mark.parametrize("storage,compressed", [("sqlite3", None), ("mcap", "png")])
def test_storages_and_compressed(tmp_path: Path, storage: str, compressed: str | None) -> None:
    spec = ToyBagSpec(frames=4, width=32, height=16, storage=storage, compressed=compressed)
    ds = BagDataset(write_toy_bag(tmp_path / "b", spec), 16, 32)
    assert len(ds) == 2
    want = torch.from_numpy(toy_image(spec, 2)).permute(2, 0, 1).float() / 255
    assert torch.equal(ds[1].images[1], want)


def test_dataloader_with_two_workers(toy_bag: Path) -> None:
    ds = BagDataset(toy_bag, 32, 64)
    first = ds[0]  # the parent opens its reader before the workers fork: they must open their own
    loader = DataLoader(ds, batch_size=2, num_workers=2, shuffle=False, collate_fn=collate)
    batches = list(loader)
    assert len(batches) == 3
    assert batches[0].images.shape == (2, 3, 3, 32, 64)
    stamps = torch.cat([b.stamps_ns[:, 1] for b in batches])
    assert stamps.tolist() == [SPEC.t0_ns + k * 100_000_000 for k in range(1, 7)]
    assert torch.equal(batches[1].images[0], ds[2].images)
    assert torch.equal(batches[0].images[0], first.images)


def test_many_bags_in_one_dataset(tmp_path: Path, toy_bag: Path) -> None:
    other = write_toy_bag(tmp_path / "other", ToyBagSpec(frames=5, width=64, height=32, storage="sqlite3", seed=7))
    ds = BagDataset([toy_bag, other], 32, 64)
    assert len(ds) == 6 + 3 and [p.name for p in ds.bags] == ["bag", "other"]
    s = ds[7]
    assert int(s.bag_index) == 1 and s.frame_index.tolist() == [1, 2, 3]
    want = torch.from_numpy(toy_image(ToyBagSpec(seed=7), 2)).permute(2, 0, 1).float() / 255
    assert torch.equal(s.images[1], want)


def test_time_offset_shifts_the_imu_window(toy_bag: Path) -> None:
    ds = BagDataset(toy_bag, 32, 64, time_offset_ns=3_000_000)
    s = ds[0]
    assert int(s.next.stamps_ns[0]) == int(s.stamps_ns[1]) + 3_000_000


def test_errors(tmp_path: Path, toy_bag: Path) -> None:
    with pytest.raises(DatasetError, match=r"no usable triplet.*IMU gap"):
        BagDataset(toy_bag, 32, 64, max_imu_gap_s=0.001)
    with pytest.raises(DatasetError, match="image size must be positive"):
        BagDataset(toy_bag, 0, 64)
    with pytest.raises(DatasetError, match="no IMU stream on /imu/other: set BagTopics"):
        BagDataset(toy_bag, 16, 32, topics=BagTopics(imu="/imu/other"))
    with pytest.raises(DatasetError, match="2 x too many IMU samples"):
        BagDataset(write_toy_bag(tmp_path / "b3", ToyBagSpec(frames=3)), 16, 32, max_imu_samples=5)


def test_direct_mcap_reads_match_range_reads(toy_bag: Path) -> None:
    ds = BagDataset(toy_bag, 32, 64)
    entry = ds._entries[0]
    assert entry.image_loc is not None and (entry.image_loc[:, 1] > 0).all()  # uncompressed mcap: by offset
    direct = ds[3]
    entry.image_loc = entry.image_loc + 1  # wrong offsets are detected and fall back to range reads
    assert ds._direct_read(0, [2, 3, 4], 3) is None
    fallback = ds[3]
    for a, b in ((direct.images, fallback.images), (direct.gt.depth, fallback.gt.depth)):
        assert torch.allclose(a, b, equal_nan=True, rtol=0, atol=0)
    ds.close()


def test_frame_stride_triplets_span_every_other_frame(toy_bag: Path) -> None:
    ds = BagDataset(toy_bag, 32, 64, frame_stride=2, dtype=torch.float64)
    # 8 frames -> phases (0, 2, 4, 6) and (1, 3, 5, 7), two triplets each
    assert len(ds) == 4 and len(ds.bags) == 2 and ds.rejected == []
    seen = set()
    for i in range(len(ds)):
        s = ds[i]
        stamps = ((s.stamps_ns - SPEC.t0_ns) // 100_000_000).tolist()
        assert stamps[1] - stamps[0] == stamps[2] - stamps[1] == 2
        seen.add(stamps[1])
        for j, k in enumerate(stamps):  # the images are the bag's frames k-2, k, k+2
            want = torch.from_numpy(toy_image(SPEC, k)).permute(2, 0, 1).double() / 255
            assert torch.allclose(s.images[j].double(), want, atol=1e-6)
        assert float(s.prev.dt) == pytest.approx(0.2) and float(s.next.dt) == pytest.approx(0.2)
        assert int(s.next.mask.sum()) == 22  # 20 samples inside + 2 interpolated ends
        assert s.gt is not None and s.gt.T_ck_ck1 is not None and s.gt.v_ck is not None and s.gt.g_ck is not None
        # the IMU over the whole 0.2 s reproduces the ground-truth motion between frames k and k+2
        t = camera_centric_motion(s.next.preintegration(), s.T_cb, s.gt.v_ck, s.gt.g_ck)
        assert float((t[:3, 3] - s.gt.T_ck_ck1[:3, 3]).norm()) < 2e-4
        assert float(s.gt.T_ck_ck1[2, 3]) == pytest.approx(2.0, abs=5e-3)  # 2 m at 10 m/s
    assert seen == {2, 3, 4, 5}
    for bad in (0, -1, 1.5):
        with pytest.raises(DatasetError, match="frame_stride"):
            BagDataset(toy_bag, 32, 64, frame_stride=bad)  # type: ignore[arg-type]
