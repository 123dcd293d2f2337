"""The training step's EKF: both frame intervals fused in one batched filter call (issue #17) give what one call
per interval gives, also when the intervals have different sample counts (the shorter one padded)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from dynadepth_core.ekf import fuse_interval
from dynadepth_core.ekf.config import initial_covariance
from dynadepth_core.imu.types import ImuNoise
from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.data import collate
from dynadepth_core.training.step import TrainForward, imu_motions, select_vg, translation_gain
from dynadepth_core.training.trainer import Trainer, TrainRequest, step_options
from dynadepth_core.training.velocity import prior_covariance

from .conftest import tiny_config_dict


def _setup(tmp: Path, datasets: tuple[Any, Any]) -> tuple[Any, Any, Any]:
    cfg = config_from_dict(tiny_config_dict())
    trainer = Trainer(cfg, TrainRequest(bags=["tiny"], out_dir=tmp, device="cpu", quiet=True), datasets=datasets)
    batch = collate([trainer.train_set[i] for i in range(3)])
    with torch.no_grad():
        out = TrainForward(trainer.model, False)(batch.images.float())
    return step_options(cfg), batch, out


def _padded(iv: Any, extra: int) -> Any:
    """The same interval with ``extra`` padding samples (the last one repeated, mask False)."""
    def pad(t: torch.Tensor) -> torch.Tensor:
        return torch.cat([t, t[:, -1:].expand(t.shape[0], extra, *t.shape[2:])], dim=1)
    return dataclasses.replace(iv, stamps_ns=pad(iv.stamps_ns), gyro=pad(iv.gyro), accel=pad(iv.accel),
                               mask=torch.cat([iv.mask, torch.zeros_like(iv.mask[:, :extra])], dim=1))


def test_batched_filter_equals_one_call_per_interval(tmp_path: Path, tiny_datasets: tuple[Any, Any]) -> None:
    opts, batch, out = _setup(tmp_path, tiny_datasets)
    noise = ImuNoise()
    with torch.no_grad():
        got = imu_motions(opts, batch, out, noise)
        refs, gains, gains_t = [], [], []
        for which, pose, vg in (("prev", out.pose_prev, out.vg_prev), ("next", out.pose_next, out.vg_next)):
            prior = select_vg(opts, batch, vg, which)
            dt = opts.ekf_dtype
            P0 = prior_covariance(initial_covariance(opts.ekf, prior.v.shape[0], dt, prior.v.device), prior)
            fused = fuse_interval(batch.interval(which).imu().to(dtype=dt), batch.T_cb.float().to(dt), prior.v.to(dt),
                                  prior.g.to(dt), pose.phi.to(dt), pose.trans.to(dt), pose.cov.to(dt), noise, P0=P0,
                                  config=opts.ekf)
            refs.append(fused.T_ck_ck1.float())
            gains.append(fused.gain_norm.float())
            gains_t.append(translation_gain(fused.cov_pose_prior, pose.cov.to(dt)).float())
    torch.testing.assert_close(got.T_ckm1_ck, refs[0], rtol=0, atol=1e-6)
    torch.testing.assert_close(got.T_ck_ck1, refs[1], rtol=0, atol=1e-6)
    assert got.gain_norm is not None and got.gain_trans is not None
    torch.testing.assert_close(got.gain_norm, torch.cat(gains).mean(), rtol=1e-6, atol=0)
    torch.testing.assert_close(got.gain_trans, torch.cat(gains_t), rtol=1e-5, atol=1e-9)
    assert float(got.gain_norm) > 0  # the pose net was fused, not ignored


def test_intervals_of_different_lengths_share_the_batch(tmp_path: Path, tiny_datasets: tuple[Any, Any]) -> None:
    opts, batch, out = _setup(tmp_path, tiny_datasets)
    with torch.no_grad():
        plain = imu_motions(opts, batch, out, ImuNoise())
        longer = imu_motions(opts, dataclasses.replace(batch, prev=_padded(batch.prev, 4)), out, ImuNoise())
    assert batch.prev.gyro.shape[1] + 4 == _padded(batch.prev, 4).gyro.shape[1]
    torch.testing.assert_close(longer.T_ckm1_ck, plain.T_ckm1_ck, rtol=0, atol=1e-6)
    torch.testing.assert_close(longer.T_ck_ck1, plain.T_ck_ck1, rtol=0, atol=1e-6)
