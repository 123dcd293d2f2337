"""The KITTI raw layout (files, stamps, OXTS, calibration chain) and the vision degradations."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dynadepth_core.data.synthetic.degrade import Degrader
from dynadepth_core.data.synthetic.drive import write_bag
from dynadepth_core.data.synthetic.kitti_raw import EARTH_RADIUS_M, KittiRawWriter, kitti_stamp
from tests.core.data.synthetic.conftest import small_drive


def _calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, val = line.partition(":")
        try:
            out[key] = np.array([float(v) for v in val.split()])
        except ValueError:
            continue
    return out


def _rt(c: dict[str, np.ndarray]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = c["R"].reshape(3, 3), c["T"]
    return T


def test_kitti_raw_layout_oxts_and_calibration(tmp_path: Path) -> None:
    drive = small_drive(frames=4, render_right=True, seed=2)
    kitti = KittiRawWriter(tmp_path / "kitti", drive)
    write_bag(drive, tmp_path / "bag", progress=False, on_frame=kitti.add_frame)
    root = kitti.finish()
    day = root / "2011_09_26"
    sync = day / "2011_09_26_drive_0003_sync"
    assert sorted(p.name for p in (sync / "image_02" / "data").iterdir())[-1] == "0000000003.png"
    left = np.asarray(Image.open(sync / "image_02" / "data" / "0000000001.png"))
    right = np.asarray(Image.open(sync / "image_03" / "data" / "0000000001.png"))
    assert left.shape == right.shape == (48, 160, 3) and not np.array_equal(left, right)
    stamps, times = drive.frame_times()
    lines = (sync / "image_02" / "timestamps.txt").read_text().splitlines()
    assert lines == [kitti_stamp(int(s)) for s in stamps]
    assert lines[0] == "2011-09-26 01:20:00.000000000" and lines[1] == "2011-09-26 01:20:00.100000000"
    ext = day / "2011_09_26_drive_0003_extract" / "oxts"
    imu = drive.imu()
    assert len(list((ext / "data").iterdir())) == len(imu.stamps_ns)
    recs = np.array(
        [[float(v) for v in (sync / "oxts" / "data" / f"{i:010d}.txt").read_text().split()] for i in range(4)]
    )
    assert recs.shape == (4, 30)
    # The devkit's Mercator pose (scale from the first fix) gives back the street-frame motion.
    scale = math.cos(math.radians(recs[0, 0]))
    mx = scale * np.radians(recs[:, 1]) * EARTH_RADIUS_M
    my = scale * EARTH_RADIUS_M * np.log(np.tan(np.radians(90.0 + recs[:, 0]) / 2.0))
    st = drive.trajectory.state(times)
    rel = np.stack((mx - mx[0], my - my[0], recs[:, 2] - recs[0, 2]), 1)
    np.testing.assert_allclose(rel, st.p_wb - st.p_wb[0], atol=1e-3)
    # Specific force and rates (noise-free drive): ax..az and wx..wz are the IMU signals.
    np.testing.assert_allclose(recs[0, 11:14], imu.accel[20], atol=1e-9)
    np.testing.assert_allclose(recs[0, 17:20], imu.gyro[20], atol=1e-9)
    assert recs[0, 16] == pytest.approx(9.8, abs=0.5)  # au: up specific force
    # Calibration chain: P_rect_02 R_rect_00 T_cam0_velo T_velo_imu reproduces K and T_cb.
    cam = _calib(day / "calib_cam_to_cam.txt")
    T_velo_imu = _rt(_calib(day / "calib_imu_to_velo.txt"))
    T_cam0_velo = _rt(_calib(day / "calib_velo_to_cam.txt"))
    P2, P3 = cam["P_rect_02"].reshape(3, 4), cam["P_rect_03"].reshape(3, 4)
    np.testing.assert_allclose(P2[:, :3], drive.K, atol=1e-9)
    T_c2_c0 = np.eye(4)
    T_c2_c0[0, 3] = P2[0, 3] / P2[0, 0]
    R_rect = np.eye(4)
    R_rect[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    np.testing.assert_allclose(T_c2_c0 @ R_rect @ T_cam0_velo @ T_velo_imu, drive.cfg.rig.T_cb(), atol=1e-9)
    assert (P2[0, 3] - P3[0, 3]) / P2[0, 0] == pytest.approx(0.54)
    assert cam["S_rect_02"].tolist() == [160.0, 48.0]


def test_illumination_changes_each_frame_independently() -> None:
    deg = Degrader("illumination", seed=1, width=64, height=32)
    img = np.random.default_rng(0).uniform(0.2, 0.8, (32, 64, 3)).astype(np.float32)
    clean = np.rint(img * 255).astype(np.uint8)
    outs = [deg.apply(k, img) for k in range(6)]
    params = [deg.params(k) for k in range(6)]
    assert len({(p["contrast"], p["brightness"]) for p in params}) == 6
    for p in params:
        assert -0.5 <= float(p["contrast"]) <= 0.5 and -0.5 <= float(p["brightness"]) <= 0.5  # type: ignore[arg-type]
    assert all(np.abs(o.astype(int) - clean.astype(int)).mean() > 1.0 for o in outs)
    np.testing.assert_array_equal(Degrader("illumination", 1, 64, 32).apply(3, img), outs[3])


def test_black_squares_scaled_to_the_resolution() -> None:
    deg = Degrader("moving-objects", seed=0, width=640, height=192)
    assert deg.square_px == round(150 * math.sqrt(640 / 1242 * 192 / 375))  # 77 px at 640 x 192
    img = np.full((192, 640, 3), 0.5, np.float32)
    out = deg.apply(0, img)
    black = (out == 0).all(2)
    s = deg.square_px
    assert s * s <= black.sum() <= 3 * s * s
    for x, y in deg.params(0)["squares"]:  # type: ignore[union-attr]
        assert black[y : y + s, x : x + s].all()
    assert not np.array_equal(deg.apply(1, img), out)
    assert np.array_equal(Degrader("none", 0, 640, 192).apply(0, img), np.full((192, 640, 3), 128, np.uint8))
