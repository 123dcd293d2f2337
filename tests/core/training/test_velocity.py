"""Velocity/gravity sources of the IMU warp (issue #18): no ground truth outside 'oracle', errors that name the fix."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.data import CachedDataset, collate, open_bag_dataset
from dynadepth_core.training.errors import TrainingError
from dynadepth_core.training.logger import read_metrics
from dynadepth_core.training.trainer import Trainer, TrainRequest
from dynadepth_core.training.velocity import NhcParams, gnss_vehicle_vg, mean_gnss_step, oracle_vg

from .conftest import TINY_H, TINY_W, tiny_config_dict


def test_gnss_vehicle_source_matches_the_truth_within_its_covariance(tiny_bag: Path) -> None:
    """GNSS speed along the forward axis and g from Eq. 5 agree with the simulator's truth (checked only here)."""
    ds = open_bag_dataset([tiny_bag], TINY_H, TINY_W, with_gt=True)
    batch = collate([ds[i] for i in range(len(ds))])
    for which in ("prev", "next"):
        est = gnss_vehicle_vg(batch, which, NhcParams())
        gt = oracle_vg(batch, which, 1e-4, 1e-8)
        assert bool(est.valid.all())
        err_v = est.v - gt.v
        # Mahalanobis distance of the velocity error under the source's own covariance: a few sigma at most
        d2 = (err_v[:, None, :] @ torch.linalg.solve(est.cov_v, err_v[..., None]))[:, 0, 0]
        assert float(d2.max()) < 16.0, d2
        assert float(err_v.norm(dim=1).max()) < 0.5
        angle = torch.rad2deg(torch.arccos((torch.nn.functional.normalize(est.g, dim=1)
                                           * torch.nn.functional.normalize(gt.g, dim=1)).sum(1).clamp(-1, 1)))
        assert float(angle.max()) < 8.0 and torch.allclose(est.g.norm(dim=1), torch.tensor(9.80665), atol=1e-4)


def test_training_bags_are_opened_without_ground_truth(tiny_bag: Path, tmp_path: Path) -> None:
    cfg = config_from_dict(tiny_config_dict(optim={"max_steps": 2}))
    trainer = Trainer(cfg, TrainRequest(bags=[str(tiny_bag)], out_dir=tmp_path, device="cpu", quiet=True))
    sample = trainer.train_set[0]
    assert sample.gt is None
    assert torch.isfinite(sample.gnss.speed).all()


def test_gnss_mode_without_a_gnss_topic_is_a_one_line_error(tmp_path: Path) -> None:
    bag = tmp_path / "nognss"
    subprocess.run([sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--out", str(bag), "--seed", "4",
                    "--frames", "5", "--width", str(TINY_W), "--height", str(TINY_H), "--workers", "1",
                    "--supersample", "1", "--no-gnss"], check=True, capture_output=True, timeout=300)
    cfg = config_from_dict(tiny_config_dict())
    with pytest.raises(TrainingError, match=r"/gnss/velocity.*velocity_source: imu"):
        Trainer(cfg, TrainRequest(bags=[str(bag)], out_dir=tmp_path / "run", device="cpu", quiet=True))


@pytest.mark.parametrize(
    "method",
    [
        {"velocity_source": "gnss", "gnss_velocity": "vehicle"},
        {"velocity_source": "gnss", "gnss_velocity": "nets"},
        {"velocity_source": "oracle"},
        {"velocity_source": "gnss", "gnss_velocity": "vehicle", "imu_accel": False},
    ],
    ids=["gnss-vehicle", "gnss-nets", "oracle", "constant-velocity"],
)
def test_each_mode_trains_real_steps(tiny_bag: Path, tmp_path: Path, method: dict[str, Any]) -> None:
    cfg = config_from_dict(tiny_config_dict(method=method, optim={"max_steps": 3}))
    trainer = Trainer(cfg, TrainRequest(bags=[str(tiny_bag)], out_dir=tmp_path, device="cpu", quiet=True))
    trainer.run()
    rows = read_metrics(tmp_path / "metrics.csv")
    assert len(rows) == 3
    gain = float(rows[-1]["ekf_gain_trans"])
    assert 0.0 < gain < 1.0
    assert float(rows[-1]["loss_imu"]) > 0
    if method.get("gnss_velocity") == "nets":
        assert float(rows[-1]["loss_vg"]) > 0  # |v| tied to the GNSS speed


def test_pose_translation_starts_at_the_mean_gnss_step(tiny_bag: Path, tmp_path: Path) -> None:
    """method.pose_trans_init 'auto' (gnss source): the translation head starts at the bags' mean GNSS
    step along the forward axis (no ground truth); the cached and the indexed dataset agree; 'none'
    (the default) leaves the original near-zero start."""
    ds = open_bag_dataset([tiny_bag], TINY_H, TINY_W)
    direct = mean_gnss_step(ds)
    cached = mean_gnss_step(CachedDataset(ds, show_progress=False))
    assert direct is not None and cached is not None
    assert torch.allclose(direct, cached, atol=1e-4), (direct, cached)
    assert 0.3 < float(direct.norm()) < 3.0  # ~1 m per 10 Hz frame of the simulated drive
    cfg = config_from_dict(tiny_config_dict(method={"pose_trans_init": "auto"}, optim={"max_steps": 2}))
    trainer = Trainer(cfg, TrainRequest(bags=[str(tiny_bag)], out_dir=tmp_path / "a", device="cpu", quiet=True))
    assert trainer.pose_trans_init is not None
    assert torch.allclose(torch.tensor(trainer.pose_trans_init), direct, atol=1e-4)
    pose = trainer.model.pose_net
    with torch.no_grad():
        pose.decoder.conv2.weight[3:6].zero_()  # bias only: the head outputs exactly the init
        img = torch.rand(2, 3, TINY_H, TINY_W)
        out, _ = pose(img, img.flip(0))
    assert torch.allclose(out.trans, direct.expand(2, 3), atol=1e-5)
    off = config_from_dict(tiny_config_dict(method={"pose_trans_init": "none"}, optim={"max_steps": 2}))
    t_off = Trainer(off, TrainRequest(bags=[str(tiny_bag)], out_dir=tmp_path / "b", device="cpu", quiet=True))
    assert t_off.pose_trans_init is None
    with torch.no_grad():
        out_off, _ = t_off.model.pose_net(img, img.flip(0))
    assert float(out_off.trans.norm(dim=1).max()) < 0.3 * float(direct.norm())
