# ruff: noqa: E501
"""KITTI raw parsing: timestamps (UTC, any TZ), calibration chain per camera, OXTS records."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.data.kitti import KittiError, load_calib, parse_stamp_ns
from dynadepth_core.data.kitti.oxts import MercatorOrigin, inverse_mercator, parse_oxts_line, rotation_from_rpy

CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_02: 1.242000e+03 3.750000e+02
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_rect_03: 1.242000e+03 3.750000e+02
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
"""
IMU_TO_VELO = """calib_time: 25-May-2012 16:47:16
R: 9.999976e-01 7.553071e-04 -2.035826e-03 -7.854027e-04 9.998898e-01 -1.482298e-02 2.024406e-03 1.482454e-02 9.998881e-01
T: -8.086759e-01 3.195559e-01 -7.997231e-01
"""
VELO_TO_CAM = """calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
"""


@pytest.fixture
def calib_dir(tmp_path: Path) -> Path:
    (tmp_path / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM)
    (tmp_path / "calib_imu_to_velo.txt").write_text(IMU_TO_VELO)
    (tmp_path / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    return tmp_path


def test_timestamp_parse_exact_ns() -> None:
    assert parse_stamp_ns("2011-09-26 13:02:25.964389445") == 1317042145_964389445
    assert parse_stamp_ns("1970-01-01 00:00:00.000000001") == 1
    assert parse_stamp_ns("2011-09-26 13:02:25.5") == 1317042145_500000000
    with pytest.raises(KittiError, match="bad KITTI timestamp"):
        parse_stamp_ns("2011-09-26 25:61")


@pytest.mark.parametrize("tz", ["America/Los_Angeles", "UTC", "Asia/Kolkata"])
def test_timestamp_independent_of_time_zone(tz: str) -> None:
    code = "from dynadepth_core.data.kitti import parse_stamp_ns; print(parse_stamp_ns('2011-09-26 13:02:25.964389445'))"
    env = dict(os.environ, TZ=tz)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True, timeout=60)
    assert int(out.stdout) == 1317042145_964389445


def test_right_camera_differs_from_left_by_the_baseline_only(calib_dir: Path) -> None:
    calib = load_calib(calib_dir)
    t2, t3 = calib.camera("02").T_cam_imu, calib.camera("03").T_cam_imu
    t_cam3_cam2 = t3 @ np.linalg.inv(t2)
    np.testing.assert_allclose(t_cam3_cam2[:3, :3], np.eye(3), atol=1e-12)
    baseline = t_cam3_cam2[:3, 3]
    # P_rect_0x = K [I | t]: t_x = P[0, 3] / fx (0.0622 m and -0.4706 m), so the cameras are 0.5327 m apart.
    expected = np.linalg.solve(calib.camera("03").K, calib.camera("03").P_rect[:, 3]) - np.linalg.solve(
        calib.camera("02").K, calib.camera("02").P_rect[:, 3]
    )
    np.testing.assert_allclose(baseline, expected, atol=1e-12)
    assert abs(baseline[0] + 0.5327) < 2e-3
    # The IMU sits about 1.1 m behind and 0.3 m left of camera 02 (KITTI rig): z (forward) negative.
    p_cam2_imu = t2[:3, 3]
    assert -1.2 < p_cam2_imu[2] < -0.9


def test_calib_errors_name_the_file(calib_dir: Path) -> None:
    (calib_dir / "calib_imu_to_velo.txt").write_text("R: 1 0 0\n")
    with pytest.raises(KittiError, match=r"calib_imu_to_velo.txt: entry 'R'"):
        load_calib(calib_dir)
    with pytest.raises(KittiError, match="missing calibration file"):
        load_calib(calib_dir / "nope")


def test_oxts_line_parsing_counts_garbage() -> None:
    good = " ".join(["49.0", "8.4", "110.0"] + ["0.1"] * 22 + ["4", "10", "4", "4", "0"])
    assert parse_oxts_line(good) is not None and parse_oxts_line(good).shape == (30,)  # type: ignore[union-attr]
    assert parse_oxts_line(good[: len(good) // 2]) is None
    assert parse_oxts_line(good.replace("8.4", "8.4x")) is None
    assert parse_oxts_line(good.replace("110.0", "nan")) is None


def test_mercator_round_trip_and_rpy() -> None:
    origin = MercatorOrigin.from_first_fix(49.011, 8.4237, 112.0)
    lat = np.array([49.011, 49.0115, 49.012])
    lon = np.array([8.4237, 8.4240, 8.4250])
    p = origin.position(lat, lon, np.array([112.0, 112.5, 113.0]))
    np.testing.assert_allclose(p[0], 0.0, atol=1e-6)
    # 0.001 deg of latitude is about 111 m * cos-scaled Mercator factor ~ 1: north is +y.
    assert 100 < p[2, 1] < 120 and p[2, 0] > 0
    back_lat, back_lon = inverse_mercator(origin.scale, p[:, 0] + origin.origin_m[0], p[:, 1] + origin.origin_m[1])
    np.testing.assert_allclose(back_lat, lat, atol=1e-9)
    np.testing.assert_allclose(back_lon, lon, atol=1e-9)
    r = rotation_from_rpy(np.array([0.0]), np.array([0.0]), np.array([np.pi / 2]))[0]
    np.testing.assert_allclose(r @ np.array([1.0, 0, 0]), [0, 1, 0], atol=1e-12)  # yaw 90 deg: x forward -> north
