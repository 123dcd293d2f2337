"""kitti2bag on the real (downscaled) KITTI drive of ../shared/data/real: scaled intrinsics, /gnss/velocity."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.convert import camera_info_K, gnss_velocity_msg_arrays
from dynadepth_core.data.kitti.calib import load_calib
from dynadepth_core.data.kitti.converter import ConversionSummary, ConvertOptions, convert_drive
from dynadepth_core.data.kitti.errors import KittiError
from dynadepth_core.data.kitti.oxts import field, read_oxts_file
from dynadepth_core.data.kitti.timestamps import read_timestamps
from tests.real_data import real_folder

DRIVE = "2011_09_26_drive_0001_sync"


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, ConversionSummary]:
    day = real_folder("kitti_raw_downscaled") / "2011_09_26"
    out = tmp_path_factory.mktemp("kitti_real") / "bag"
    summary = convert_drive(ConvertOptions(drive_dir=day / DRIVE, calib_dir=day, out_dir=out, cameras=("02", "03"),
                                           progress=False))
    return day, out, summary


def test_downscaled_pngs_get_scaled_K_and_P_and_one_warning_per_camera(
    converted: tuple[Path, Path, ConversionSummary],
) -> None:
    day, out, summary = converted
    cal = load_calib(day).camera("02")
    assert (cal.width, cal.height) == (1242, 375)
    with BagReader(out) as r:
        info = next(iter(r.messages(["/camera_02/camera_info"])))[2]
        img = next(iter(r.messages(["/camera_02/image_raw"])))[2]
    assert (img.width, img.height) == (info.width, info.height) == (497, 150)
    K = camera_info_K(info)
    sx, sy = 497 / 1242, 150 / 375
    np.testing.assert_allclose(K[0, 0], cal.K[0, 0] * sx)
    np.testing.assert_allclose(K[1, 1], cal.K[1, 1] * sy)
    np.testing.assert_allclose(K[0, 2], (cal.K[0, 2] + 0.5) * sx - 0.5)
    assert 0 < K[0, 2] < 497 and 0 < K[1, 2] < 150  # the principal point is inside the image again
    P = np.asarray(info.p).reshape(3, 4)
    np.testing.assert_allclose(P[:, :3], K)
    np.testing.assert_allclose(P[0, 3], cal.P_rect[0, 3] * sx)  # the baseline term scales with fx
    lines = [w for w in summary.warnings if "S_rect_0" in w]
    assert len(lines) == 2 and all("scaled" in w and "\n" not in w for w in lines)


def test_gnss_velocity_round_trip(converted: tuple[Path, Path, ConversionSummary]) -> None:
    day, out, _ = converted
    oxts_dir = day / DRIVE / "oxts"
    stamps = read_timestamps(oxts_dir / "timestamps.txt")
    by_stamp = {s: i for i, s in enumerate(stamps) if s is not None}
    with BagReader(out) as r:
        assert r.topics()["/gnss/velocity"][0] == "geometry_msgs/msg/TwistWithCovarianceStamped"
        msgs = [m for _, _, m in r.messages(["/gnss/velocity"])]
        n_imu = r.topics()["/imu/data"][1]
    assert len(msgs) == n_imu >= 5  # one per OXTS record written
    for msg in msgs:
        stamp, v, var = gnss_velocity_msg_arrays(msg)
        rec = read_oxts_file(oxts_dir / "data" / f"{by_stamp[stamp]:010d}.txt")
        assert rec is not None and msg.header.frame_id == "enu"
        np.testing.assert_allclose(v, [field(rec, "ve"), field(rec, "vn"), field(rec, "vu")])
        np.testing.assert_allclose(var, np.full(3, max(float(field(rec, "vel_accuracy")) ** 2, 0.01)))
        cov = np.asarray(msg.twist.covariance).reshape(6, 6)
        assert np.all(np.diag(cov)[3:] == -1.0) and not np.any(np.asarray(msg.twist.twist.angular.x))
    speed = np.linalg.norm(gnss_velocity_msg_arrays(msgs[0])[1])
    assert 5.0 < speed < 20.0  # the drive moves at city speed


def test_a_cropped_drive_is_refused_with_a_clear_message(tmp_path: Path) -> None:
    day = tmp_path / "2011_09_26"
    shutil.copytree(real_folder("kitti_raw_downscaled") / "2011_09_26", day)
    for png in (day / DRIVE / "image_02" / "data").glob("*.png"):
        cv2.imwrite(str(png), cv2.imread(str(png))[:, :400])  # 400x150: a crop, not a scale
    with pytest.raises(KittiError, match=r"PNGs are 400x150 but S_rect_02 is 1242x375 \(aspect"):
        convert_drive(ConvertOptions(drive_dir=day / DRIVE, calib_dir=day, out_dir=tmp_path / "bag", progress=False))
    assert not (tmp_path / "bag").exists()
