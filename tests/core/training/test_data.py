"""CachedDataset keeps what a training step needs in compact form and gives back the dataset's samples."""

from __future__ import annotations

import tempfile
from pathlib import Path

import torch

from dynadepth_core.training.data import CachedDataset, open_bag_dataset, trim_heap

from .conftest import TINY_H, TINY_W


def test_cache_returns_the_samples_it_stored(tiny_bag: Path) -> None:
    base = open_bag_dataset([tiny_bag], TINY_H, TINY_W, with_gt=True)
    train = CachedDataset(base, drop_gt_depth=True, show_progress=False, limit=2)
    val = CachedDataset(base, show_progress=False, limit=2)
    assert len(train) == 2 and train.items[0].images.dtype == torch.uint8
    s, t, v = base[1], train[1], val[1]
    assert t.images.dtype == torch.float32 and torch.allclose(t.images, s.images, atol=0.5 / 255)
    assert t.gt is not None and t.gt.depth is None and torch.equal(t.gt.T_ck_ck1, s.gt.T_ck_ck1)
    assert v.gt is not None and v.gt.depth is not None and val.items[1].gt.depth.dtype == torch.float16
    assert torch.allclose(v.gt.depth, s.gt.depth, rtol=1e-3, equal_nan=True)
    assert torch.equal(t.next.gyro, s.next.gyro) and torch.equal(t.gnss.speed, s.gnss.speed)
    depth_only = CachedDataset(base, drop_gt_depth=True, show_progress=False, limit=1)
    assert depth_only[0].gt is not None  # the GT motion stays (the oracle row reads it)
    no_gt = open_bag_dataset([tiny_bag], TINY_H, TINY_W, with_gt=False)
    assert CachedDataset(no_gt, drop_gt_depth=True, show_progress=False, limit=1)[0].gt is None


def test_cache_stores_the_bag_images_exactly_without_a_float_copy(tiny_bag: Path) -> None:
    """The cache takes the bag's decoded uint8 images as they are (no float copy to convert, the
    cause of the ~20 GB heap of the recipe's run) and they equal the float images of ``base[i]``
    rounded back; a base without ``sample()`` (a plain list) still has its float images converted."""
    base = open_bag_dataset([tiny_bag], TINY_H, TINY_W, with_gt=True)
    assert base.sample(0, uint8_images=True).images.dtype == torch.uint8  # type: ignore[attr-defined]
    val = CachedDataset(base, show_progress=False, limit=3)
    plain = CachedDataset([base[i] for i in range(3)], show_progress=False)  # type: ignore[arg-type]
    for i in range(3):
        s = base[i]
        want = (s.images.clamp(0, 1) * 255.0).round().to(torch.uint8)
        assert torch.equal(val.items[i].images, want) and torch.equal(plain.items[i].images, want)
        assert torch.equal(val[i].images, s.images)  # the round trip float -> uint8 -> float is exact
        assert val.items[i].gt is not None and s.gt is not None and s.gt.depth is not None
        torch.testing.assert_close(val.items[i].gt.depth, s.gt.depth.half(), rtol=0, atol=0, equal_nan=True)  # type: ignore[union-attr]


def test_trim_heap_runs_here() -> None:
    """glibc (this project's Linux targets) has malloc_trim; elsewhere trim_heap says False."""
    import platform

    got = trim_heap()
    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert got is True



_MMAPPED = """
import ctypes, sys, torch
from dynadepth_core.training.data import keep_heap_for_steps
class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
if sys.argv[1] == "1":
    assert keep_heap_for_steps()
before = libc.mallinfo2().hblkhd
x = torch.empty(5 << 20)  # a 20 MB activation
print((libc.mallinfo2().hblkhd - before) / 2**20)
"""


def test_keep_heap_serves_a_steps_blocks_from_the_heap_and_the_trainer_sets_it(monkeypatch, tiny_bag: Path) -> None:
    """By default glibc maps a 20 MB block afresh (``mmap``: new pages the kernel faults in and zeroes, each step:
    the training step's 17,000-28,000 minor faults, ~0-640 with ``keep_heap_for_steps``; docs/PERFORMANCE.md);
    with it the block comes from the heap (glibc's ``mallinfo2().hblkhd``, the bytes in mapped blocks, does not
    grow). Each way in a fresh process: mallopt is process-wide. The trainer sets it unless ``run.keep_heap`` is
    off."""
    import platform
    import subprocess
    import sys

    from dynadepth_core.training import trainer as trainer_mod

    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        mapped = {k: float(subprocess.run([sys.executable, "-c", _MMAPPED, k], check=True, capture_output=True,
                                          text=True, timeout=120).stdout.split()[-1]) for k in ("0", "1")}
        assert mapped["0"] >= 20.0 and mapped["1"] == 0.0, mapped
    calls: list[int] = []
    monkeypatch.setattr(trainer_mod, "keep_heap_for_steps", lambda: calls.append(1) or True)
    from dynadepth_core.training.config import config_from_dict

    for keep in (True, False):
        cfg = config_from_dict({"model": {"preset": "cpu", "height": TINY_H, "width": TINY_W},
                                "optim": {"batch_size": 2, "max_steps": 1}, "run": {"keep_heap": keep}})
        with tempfile.TemporaryDirectory() as tmp:
            trainer_mod.Trainer(cfg, trainer_mod.TrainRequest(bags=[tiny_bag], out_dir=Path(tmp) / "r",
                                                              device="cpu", quiet=True))
    assert calls == [1]
