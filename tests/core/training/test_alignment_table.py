"""``velocity_source: imu``: the windowed alignment table (issue #18) recovers v and g without any speed sensor."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dynadepth_core.data.dataset import BagDataset
from dynadepth_core.geometry.so3_np import so3_log
from dynadepth_core.training.alignment_table import AlignmentTable
from dynadepth_core.training.config import config_from_dict
from dynadepth_core.training.data import collate
from dynadepth_core.training.logger import read_metrics
from dynadepth_core.training.trainer import Trainer, TrainRequest

from .conftest import TINY_H, TINY_W, tiny_config_dict


@pytest.fixture(scope="module")
def handheld_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("hh") / "handheld"
    subprocess.run([sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--motion", "handheld", "--out", str(out),
                    "--seed", "7", "--frames", "42", "--width", str(TINY_W), "--height", str(TINY_H),
                    "--workers", "1", "--supersample", "1"], check=True, capture_output=True, timeout=600)
    return out


def _intervals_from_truth(ds: BagDataset, rel_noise: float, rng: np.random.Generator) -> dict[int, dict]:
    """What the pose net would give if it were exact up to a scale of 0.5 plus 'rel_noise' of the step."""
    out: dict[int, dict] = {}
    for i in range(len(ds)):
        s = ds[i]
        k = int(s.frame_index[1])
        T = s.gt.T_ck_ck1.double().numpy()
        p = T[:3, 3] * 0.5
        p = p + rng.normal(0.0, rel_noise * np.linalg.norm(p) + 1e-4, 3)
        cov = np.diag([1e-6] * 3 + [(rel_noise * np.linalg.norm(p) + 1e-4) ** 2] * 3)
        out[k] = {"phi": so3_log(T[:3, :3]), "p": p, "cov": cov,
                  "dR": s.next.delta_R.double().numpy(), "alpha": s.next.alpha.double().numpy(),
                  "beta": s.next.beta.double().numpy(), "dt": s.next.dt.double().numpy(),
                  "T_cb": s.T_cb.double().numpy()}
    return out


def test_table_recovers_metric_velocity_and_gravity_on_handheld_motion(handheld_bag: Path) -> None:
    ds = BagDataset(handheld_bag, TINY_H, TINY_W, with_gt=True)
    intervals = _intervals_from_truth(ds, 0.02, np.random.default_rng(0))
    table = AlignmentTable(window=30, stride=5)
    from dynadepth_core.training.alignment_table import AlignmentStats

    stats = AlignmentStats()
    table._align_bag(0, intervals, stats, table.entries)
    assert stats.good >= 1, stats.summary()
    assert np.median(stats.scales) == pytest.approx(2.0, rel=0.05)  # the visual poses were half-scale
    batch = table.augment(collate([ds[i] for i in range(len(ds))]))
    ok = batch.next.align.valid
    assert float(ok.float().mean()) > 0.9
    err_v = (batch.next.align.v[ok] - batch.gt.v_ck[ok].double()).norm(dim=1)
    speed = batch.gt.v_ck[ok].double().norm(dim=1)
    assert float((err_v / speed).median()) < 0.1
    cos = torch.nn.functional.cosine_similarity(batch.next.align.g[ok], batch.gt.g_ck[ok].double(), dim=1)
    assert float(torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).max()) < 5.0


def test_constant_velocity_windows_are_skipped_and_counted(handheld_bag: Path) -> None:
    """Without excitation (a straight, constant-velocity clip: here faked by zero accelerometer terms) no
    window is used; the reason is counted instead of a garbage scale."""
    ds = BagDataset(handheld_bag, TINY_H, TINY_W, with_gt=True)
    intervals = _intervals_from_truth(ds, 0.0, np.random.default_rng(1))
    for x in intervals.values():  # a perfectly straight constant-velocity clip
        x["phi"], x["dR"] = np.zeros(3), np.eye(3)
        x["p"] = np.array([0.0, 0.0, 0.5])
        dt = float(x["dt"])
        g_b = x["T_cb"][:3, :3].T @ np.array([0.0, -9.80665, 0.0])
        x["beta"], x["alpha"] = g_b * dt, 0.5 * g_b * dt * dt
    table = AlignmentTable(window=20, stride=5)
    from dynadepth_core.training.alignment_table import AlignmentStats

    stats = AlignmentStats()
    table._align_bag(0, intervals, stats, table.entries)
    assert stats.windows >= 2 and stats.good == 0 and sum(stats.skipped.values()) == stats.windows
    assert table.entries == {}


def test_imu_mode_trains_real_steps_and_resumes_its_table(handheld_bag: Path, tmp_path: Path) -> None:
    method = {"velocity_source": "imu", "align_window": 20, "align_stride": 10, "align_start": 0,
              "align_refresh_every": 2}
    cfg = config_from_dict(tiny_config_dict(method=method, optim={"max_steps": 3}))
    trainer = Trainer(cfg, TrainRequest(bags=[str(handheld_bag)], out_dir=tmp_path, device="cpu", quiet=True))
    trainer.run()
    rows = read_metrics(tmp_path / "metrics.csv")
    assert len(rows) == 3 and rows[0]["align_windows_good"] != ""
    ckpt = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)
    assert "alignment_table" in ckpt and ckpt["alignment_table"]["stats"]["windows"] >= 1


def test_gyro_fallback_gives_samples_without_alignment_the_gyro_rotation(handheld_bag: Path, tmp_path: Path) -> None:
    """method.align_gyro_fallback: before any good alignment window, the IMU motion of a sample is the
    gyro's rotation (R_cb dR R_bc) with the pose net's translation, and the IMU terms train on it."""
    from dynadepth_core.imu.types import ImuNoise
    from dynadepth_core.training.step import TrainForward, imu_motions
    from dynadepth_core.training.trainer import step_options

    method = {"velocity_source": "imu", "align_start": 1000, "align_gyro_fallback": True}
    cfg = config_from_dict(tiny_config_dict(method=method, optim={"max_steps": 2}))
    trainer = Trainer(cfg, TrainRequest(bags=[str(handheld_bag)], out_dir=tmp_path, device="cpu", quiet=True))
    assert trainer.align_table is not None
    batch = trainer.align_table.augment(collate([trainer.train_set[i] for i in range(3)]))  # an empty table
    with torch.no_grad():
        out = TrainForward(trainer.model, False)(batch.images.float())
        motions = imu_motions(step_options(cfg), batch, out, ImuNoise())
    assert motions.valid_next is not None and not bool(motions.valid_next.any())  # no alignment yet
    R_cb = batch.T_cb.float()[:, :3, :3]
    R_gyro = R_cb @ batch.next.preintegration().delta_R.float() @ R_cb.transpose(-1, -2)
    torch.testing.assert_close(motions.T_ck_ck1[:, :3, :3], R_gyro, atol=1e-5, rtol=0)
    torch.testing.assert_close(motions.T_ck_ck1[:, :3, 3], out.pose_next.trans.float(), atol=1e-6, rtol=0)
    trainer.run()
    rows = read_metrics(tmp_path / "metrics.csv")
    assert len(rows) == 2 and all(float(r["loss_imu"]) > 0 and float(r["loss_cons"]) > 0 for r in rows)


def test_gyro_rotation_makes_the_losses_blind_to_the_pose_nets_rotation(handheld_bag: Path, tmp_path: Path) -> None:
    """method.gyro_rotation: every warp takes the gyro's rotation, so changing the pose net's rotation
    output changes no loss term (without it the visual term moves)."""
    import dataclasses

    from dynadepth_core.imu.types import ImuNoise
    from dynadepth_core.training.step import TrainForward, compute_losses
    from dynadepth_core.training.trainer import step_options

    losses = {}
    for gyro in (False, True):
        method = {"velocity_source": "imu", "align_start": 1000, "align_gyro_fallback": True, "gyro_rotation": gyro}
        cfg = config_from_dict(tiny_config_dict(method=method, optim={"max_steps": 1}))
        trainer = Trainer(cfg, TrainRequest(bags=[str(handheld_bag)], out_dir=tmp_path / str(gyro), device="cpu",
                                            quiet=True))
        assert trainer.align_table is not None
        batch = trainer.align_table.augment(collate([trainer.train_set[i] for i in range(3)]))
        opts = step_options(cfg)
        with torch.no_grad():
            out = TrainForward(trainer.model, False)(batch.images.float())
            turned = dataclasses.replace(
                out, pose_prev=dataclasses.replace(out.pose_prev, phi=out.pose_prev.phi + 0.05),
                pose_next=dataclasses.replace(out.pose_next, phi=out.pose_next.phi - 0.05))
            losses[gyro] = [compute_losses(opts, trainer.model, batch, o, ImuNoise())[1] for o in (out, turned)]
    plain, blind = losses[False], losses[True]
    assert abs(plain[0]["loss_vis"] - plain[1]["loss_vis"]) > 1e-4
    for key in ("loss_vis", "loss_imu", "loss_cons"):
        assert blind[0][key] == pytest.approx(blind[1][key], abs=1e-7), key


def test_pose_derotate_feeds_the_pose_net_the_gyro_turned_pair_and_trains(handheld_bag: Path, tmp_path: Path) -> None:
    """model.pose_derotate: the pose net's second image is turned into the first's orientation by the
    gyro's rotation (the pair then differs only by translation), in the step and in the alignment refresh;
    a derotating model without a rotation is an error; flips are off; real steps train."""
    from dynadepth_core.geometry.warp import rotate_view
    from dynadepth_core.nets.errors import NetError
    from dynadepth_core.training.step import gyro_rotation_c, pose_derotation

    method = {"velocity_source": "imu", "align_start": 1, "align_refresh_every": 2, "align_window": 20,
              "align_stride": 5, "gyro_rotation": True}
    cfg = config_from_dict(tiny_config_dict(method=method, model={"pose_derotate": True},
                                            data={"flip_prob": 0.5}, optim={"max_steps": 3}))
    assert cfg.effective_flip_prob() == 0.0
    trainer = Trainer(cfg, TrainRequest(bags=[str(handheld_bag)], out_dir=tmp_path, device="cpu", quiet=True))
    model = trainer.model
    batch = collate([trainer.train_set[i] for i in range(3)])
    rot = pose_derotation(model, batch)
    assert rot is not None
    K, _, R_next = rot
    torch.testing.assert_close(R_next, gyro_rotation_c(batch.T_cb.float(), batch.next.delta_R))
    angle = torch.linalg.matrix_norm(R_next - torch.eye(3)).max()
    assert angle > 1e-3  # the handheld drive turns between frames
    i_k, i_k1 = batch.images[:, 1].float(), batch.images[:, 2].float()
    a, b = model.pose_pair(i_k, i_k1, K, R_next)
    assert a is i_k
    torch.testing.assert_close(b, rotate_view(i_k1, K, R_next.transpose(-1, -2)))
    with pytest.raises(NetError, match="gyro-derotated"):
        model.pose_pair(i_k, i_k1)
    trainer.run()
    rows = read_metrics(tmp_path / "metrics.csv")
    assert len(rows) == 3 and all(np.isfinite(float(r["loss"])) for r in rows)
    ckpt = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)
    assert ckpt["alignment_table"]["stats"]["windows"] >= 1


def test_axis_gains_undo_a_pose_net_too_long_along_the_track(handheld_bag: Path) -> None:
    """Issue #18's imu-mode failure: a net right sideways and 1.3x too long forward. Without the gains
    the table's forward velocity inherits the ratio; with them the pooled gains find it and the
    forward velocity is metric."""
    ds = BagDataset(handheld_bag, TINY_H, TINY_W, with_gt=True)
    intervals = _intervals_from_truth(ds, 0.01, np.random.default_rng(3))
    aniso = np.array([1.0, 1.0, 1.3])
    for x in intervals.values():
        x["p"] = x["p"] * aniso
        x["cov"] = x["cov"] * np.outer(np.r_[np.ones(3), aniso], np.r_[np.ones(3), aniso])
    batch = collate([ds[i] for i in range(len(ds))])
    given = {k: (x["p"].copy(), x["cov"].copy()) for k, x in intervals.items()}
    forward_ratio = {}
    for on in (False, True):
        table = AlignmentTable(window=30, stride=5, reweight=3, axis_gains=on)
        stats = table.build({0: intervals})
        assert stats.good >= 1, stats.summary()
        b = table.augment(batch)
        ok = b.next.align.valid
        forward_ratio[on] = float((b.next.align.v[ok][:, 2] / b.gt.v_ck[ok][:, 2].double()).median())
        if on:
            g = np.asarray(stats.summary()["gains"])
            assert stats.gain_windows >= 1
            assert g[2] / g[0] == pytest.approx(1 / 1.3, rel=0.06), g
    assert abs(forward_ratio[True] - 1.0) < 0.05, forward_ratio
    assert forward_ratio[False] > 1.15, forward_ratio
    for k, (p, cov) in given.items():  # build() left the caller's intervals alone
        assert np.array_equal(intervals[k]["p"], p) and np.array_equal(intervals[k]["cov"], cov)


def test_speed_sigma_covers_a_level_offset_the_imu_cannot_see(handheld_bag: Path) -> None:
    """A 'pose net' whose translation carries a constant forward offset (the flattened forward response
    the ninth session measured): the solver's covariance does not contain the error of the table's
    velocity; ``speed_sigma`` adds the level's uncertainty along v, and changes nothing else."""
    ds = BagDataset(handheld_bag, TINY_H, TINY_W, with_gt=True)
    intervals = _intervals_from_truth(ds, 0.02, np.random.default_rng(0))
    for x in intervals.values():  # +20 % of the mean step along the track, on every interval
        x["p"] = x["p"] + np.array([0.0, 0.0, 0.2 * 0.5 * 0.1 * 1.2])
    plain, wide = AlignmentTable(window=30, stride=5), AlignmentTable(window=30, stride=5, speed_sigma=0.2)
    plain.build({0: intervals})
    wide.build({0: intervals})
    assert plain.entries.keys() == wide.entries.keys() and plain.entries
    batch = collate([ds[i] for i in range(len(ds))])
    z_plain, z_wide = [], []
    for r in range(len(ds)):
        key = (0, int(batch.frame_index[r, 1]))
        if key not in plain.entries:
            continue
        (v, cv, g, cg), (v2, cv2, g2, cg2) = plain.entries[key], wide.entries[key]
        np.testing.assert_array_equal(v, v2)  # the means and gravity are untouched
        np.testing.assert_array_equal(g, g2)
        np.testing.assert_array_equal(cg, cg2)
        np.testing.assert_allclose(cv2 - cv, 0.04 * np.outer(v, v), rtol=1e-9, atol=1e-15)
        e = v - batch.gt.v_ck[r].double().numpy()
        z_plain.append(float(e @ np.linalg.solve(cv, e)))
        z_wide.append(float(e @ np.linalg.solve(cv2, e)))
    assert np.mean(z_plain) > 9.0  # overconfident: a 3-dof NEES far above 3
    assert np.mean(z_wide) < 0.5 * np.mean(z_plain)
    with pytest.raises(Exception, match="speed_sigma"):
        AlignmentTable(speed_sigma=-0.1)
    with pytest.raises(Exception, match=r"method\.align_speed_sigma"):
        config_from_dict(tiny_config_dict(method={"velocity_source": "imu", "align_speed_sigma": -1.0}))


def test_tracks_translation_gives_metric_velocities_with_the_depth_nets_depth(handheld_bag: Path) -> None:
    """``translation="tracks"``: the refresh measures every interval's translation from tracks lifted with
    the depth net's depth (here the truth's depth, to isolate the geometry: the tiny net is untrained),
    rotated by the gyro; the window's IMU scale makes the velocities metric, although the pose net is
    random. Each interval is measured once, and the stats count it."""
    cfg = config_from_dict(tiny_config_dict(method={"velocity_source": "imu"}))
    from dynadepth_core.nets.model import build_model

    torch.manual_seed(0)
    model = build_model(cfg.model)
    ds = BagDataset(handheld_bag, TINY_H, TINY_W, with_gt=True)
    table = AlignmentTable(window=20, stride=5, translation="tracks")
    order = iter(range(0, len(ds), table.batch_size))

    def truth_depth(img: torch.Tensor, K: torch.Tensor | None = None) -> torch.Tensor:
        i = next(order)
        d = torch.stack([ds[j].gt.depth for j in range(i, i + img.shape[0])])
        return torch.nan_to_num(d, nan=0.0)  # invalid pixels: no point is lifted there

    model.predict_depth = truth_depth  # type: ignore[method-assign]
    stats = table.refresh(model, ds)
    n_intervals = len(ds) + 1  # triplets k-1, k, k+1 of one unbroken run
    assert stats.track_intervals == n_intervals and stats.track_fallbacks <= 2, stats.summary()
    assert stats.good >= 1 and table.entries
    batch = collate([ds[i] for i in range(len(ds))])
    ratios = []
    for r in range(len(ds)):
        e = table.entries.get((0, int(batch.frame_index[r, 1])))
        if e is not None:
            ratios.append(np.linalg.norm(e[0]) / np.linalg.norm(batch.gt.v_ck[r].double().numpy()))
    assert len(ratios) >= len(ds) // 2
    assert np.median(ratios) == pytest.approx(1.0, abs=0.15)
    assert stats.summary()["track_intervals"] == n_intervals
    with pytest.raises(Exception, match="translation"):
        AlignmentTable(translation="flow")
    with pytest.raises(Exception, match=r"method\.align_translation"):
        config_from_dict(tiny_config_dict(method={"velocity_source": "imu", "align_translation": "flow"}))
