"""`dynadepth kitti2bag` on a KITTI-layout drive written by `dynadepth synth --kitti-raw`, against its truth."""

from __future__ import annotations

import calendar
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.convert import (
    camera_info_K,
    image_msg_to_rgb,
    imu_msg_arrays,
    odometry_msg_arrays,
    tf_static_to_transforms,
)

pytestmark = pytest.mark.xdist_group("kitti_e2e")


def _cli(args: list[str], tz: str = "UTC") -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, TZ=tz)
    return subprocess.run(
        [sys.executable, "-m", "dynadepth_core", *args], env=env, capture_output=True, text=True, timeout=300
    )


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("kitti")
    out = _cli(
        [
            "synth",
            "--out",
            str(root / "truth"),
            "--frames",
            "8",
            "--width",
            "160",
            "--height",
            "48",
            "--seed",
            "3",
            "--kitti-raw",
            str(root / "raw"),
        ]
    )
    assert out.returncode == 0, out.stderr
    day = next((root / "raw").iterdir())
    sync = next(day.glob("*_sync"))
    extract = next(day.glob("*_extract"))
    return {"root": root, "truth": root / "truth", "day": day, "sync": sync, "extract": extract}


def _convert(d: dict[str, Path], name: str, *extra: str, tz: str = "UTC") -> subprocess.CompletedProcess[str]:
    return _cli(
        [
            "kitti2bag",
            "--drive",
            str(d["sync"]),
            "--calib",
            str(d["day"]),
            "--out",
            str(d["root"] / name),
            "--no-progress",
            *extra,
        ],
        tz=tz,
    )


def _read(bag: Path) -> dict[str, list[tuple[int, object]]]:
    out: dict[str, list[tuple[int, object]]] = {}
    with BagReader(bag) as reader:
        for topic, stamp, msg in reader.messages(list(reader.topics())):
            out.setdefault(topic, []).append((stamp, msg))
    return out


def _stamp_from_string(line: str) -> int:
    date, clock = line.split()
    hms, frac = clock.split(".")
    y, mo, d = (int(x) for x in date.split("-"))
    h, mi, s = (int(x) for x in hms.split(":"))
    return calendar.timegm((y, mo, d, h, mi, s, 0, 0, 0)) * 10**9 + int(frac.ljust(9, "0"))


@pytest.fixture(scope="module")
def converted(drive: dict[str, Path]) -> dict[str, list[tuple[int, object]]]:
    proc = _convert(drive, "conv", "--extract", str(drive["extract"]), "--cameras", "02,03", tz="America/Los_Angeles")
    assert proc.returncode == 0, proc.stderr
    assert "IMU: " in proc.stdout and "100.0 Hz from extract OXTS" in proc.stdout
    return _read(drive["root"] / "conv")


def test_imu_images_intrinsics_match_the_truth(drive: dict[str, Path], converted: dict) -> None:
    truth = _read(drive["truth"])
    t_imu = {s: imu_msg_arrays(m)[1:] for s, m in truth["/imu/data"]}
    c_imu = {s: imu_msg_arrays(m)[1:] for s, m in converted["/imu/data"]}
    common = sorted(set(t_imu) & set(c_imu))
    assert len(common) >= 0.95 * len(c_imu) and len(common) > 50
    for s in common:
        np.testing.assert_allclose(c_imu[s][0], t_imu[s][0], atol=1e-6)  # gyro rad/s (text precision)
        np.testing.assert_allclose(c_imu[s][1], t_imu[s][1], atol=1e-5)  # accel m/s^2
    t_img = dict(truth["/camera/image_raw"])
    c_img = dict(converted["/camera_02/image_raw"])
    assert sorted(c_img) == sorted(t_img)
    for s, msg in c_img.items():
        np.testing.assert_array_equal(image_msg_to_rgb(msg), image_msg_to_rgb(t_img[s]))  # PNG is lossless
    assert len(converted["/camera_03/image_raw"]) == len(c_img)
    k_truth = camera_info_K(truth["/camera/camera_info"][0][1])
    np.testing.assert_allclose(camera_info_K(converted["/camera_02/camera_info"][0][1]), k_truth, rtol=1e-6)


def _static(msgs: dict) -> dict[tuple[str, str], np.ndarray]:
    return {(p, c): t for _, m in msgs["/tf_static"] for p, c, t in tf_static_to_transforms(m)}


def test_extrinsics_and_right_camera_baseline(drive: dict[str, Path], converted: dict) -> None:
    truth = _static(_read(drive["truth"]))
    conv = _static(converted)
    assert len(converted["/tf_static"]) == 1
    t_imu_cam_truth = np.linalg.inv(truth[("base_link", "imu_link")]) @ truth[("base_link", "camera_optical_frame")]
    t_imu_cam2 = np.linalg.inv(conv[("base_link", "imu_link")]) @ conv[("base_link", "camera_02_optical_frame")]
    np.testing.assert_allclose(t_imu_cam2, t_imu_cam_truth, atol=2e-6)
    t_cam3_cam2 = (
        np.linalg.inv(conv[("base_link", "camera_03_optical_frame")]) @ conv[("base_link", "camera_02_optical_frame")]
    )
    np.testing.assert_allclose(t_cam3_cam2[:3, :3], np.eye(3), atol=1e-9)  # no second rotation
    np.testing.assert_allclose(t_cam3_cam2[:3, 3], [-0.54, 0.0, 0.0], atol=1e-4)  # synthetic 0.54 m baseline


def test_ground_truth_odometry_matches(drive: dict[str, Path], converted: dict) -> None:
    truth = {s: odometry_msg_arrays(m)[1:] for s, m in _read(drive["truth"])["/ground_truth/odom"]}
    conv = {s: odometry_msg_arrays(m)[1:] for s, m in converted["/ground_truth/odom"]}
    common = sorted(set(truth) & set(conv))
    assert len(common) >= 5
    s0 = min(conv)
    for s in common:
        t_true, t_conv = truth[s][0], conv[s][0]
        t_true0 = truth[s0][0] if s0 in truth else None
        # Orientation: the odom frames are both ENU, so rotations agree directly.
        np.testing.assert_allclose(t_conv[:3, :3], t_true[:3, :3], atol=1e-5)
        if t_true0 is not None:
            np.testing.assert_allclose(t_conv[:3, 3] - conv[s0][0][:3, 3], t_true[:3, 3] - t_true0[:3, 3], atol=2e-3)


@pytest.mark.parametrize("tz", ["America/Los_Angeles", "UTC"])
def test_stamps_match_the_strings_to_the_ns(drive: dict[str, Path], tz: str) -> None:
    name = f"tz_{tz.replace('/', '_')}"
    proc = _convert(drive, name, "--extract", str(drive["extract"]), tz=tz)
    assert proc.returncode == 0, proc.stderr
    msgs = _read(drive["root"] / name)
    lines = (drive["sync"] / "image_02" / "timestamps.txt").read_text().split("\n")
    expected = [_stamp_from_string(x) for x in lines if x.strip()]
    assert [s for s, _ in msgs["/camera_02/image_raw"]] == expected
    imu_lines = (drive["extract"] / "oxts" / "timestamps.txt").read_text().split("\n")
    imu_expected = {_stamp_from_string(x) for x in imu_lines if x.strip()}
    assert {s for s, _ in msgs["/imu/data"]} <= imu_expected


def test_synced_oxts_fallback_warns_loudly(drive: dict[str, Path]) -> None:
    proc = _convert(drive, "synced")
    assert proc.returncode == 0, proc.stderr
    assert "synced OXTS (10 Hz)" in proc.stderr
    assert "rejected for IMU gaps > 50 ms: 7" in proc.stdout


def test_damaged_drive_is_skipped_and_counted(drive: dict[str, Path]) -> None:
    bad = drive["root"] / "bad"
    shutil.copytree(drive["day"], bad / drive["day"].name)
    sync = bad / drive["day"].name / drive["sync"].name
    extract = bad / drive["day"].name / drive["extract"].name
    (sync / "image_02" / "data" / "0000000003.png").unlink()
    oxts_file = extract / "oxts" / "data" / "0000000010.txt"
    oxts_file.write_text(oxts_file.read_text()[:40])  # truncated line
    stamps = (extract / "oxts" / "timestamps.txt").read_text().splitlines()
    stamps[20] = stamps[19]  # a duplicate (non-monotonic) stamp
    (extract / "oxts" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    out = drive["root"] / "bad_bag"
    proc = _cli(
        [
            "kitti2bag",
            "--drive",
            str(sync),
            "--extract",
            str(extract),
            "--calib",
            str(sync.parent),
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "image_02: missing or unreadable png: 1" in proc.stdout
    assert "oxts: missing or garbled record: 1" in proc.stdout
    assert "oxts: non-monotonic timestamp: 1" in proc.stdout
    assert len(_read(out)["/camera_02/image_raw"]) == 7


def test_fatal_errors_are_one_line_and_leave_no_bag(drive: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "never"
    proc = _cli(["kitti2bag", "--drive", str(drive["sync"]), "--calib", str(tmp_path), "--out", str(out)])
    assert proc.returncode == 2
    assert "missing calibration file" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()
    proc = _cli(
        ["kitti2bag", "--drive", str(drive["sync"]), "--calib", str(drive["day"]), "--out", str(out), "--cameras", "07"]
    )
    assert proc.returncode == 2 and "camera '07' not in the calibration" in proc.stderr
    assert not out.exists() and not list(tmp_path.glob(".*never*"))


def test_converted_bag_trains_through_the_detected_mapping(drive: dict[str, Path], converted: dict) -> None:
    """BagDataset (via the trainer's loader) reads /camera_02/... of a kitti2bag output without options."""
    from dynadepth_core.training.data import open_bag_dataset

    ds = open_bag_dataset([drive["root"] / "conv"], 64, 160)
    assert len(ds) == 6  # 8 frames -> 6 triplets, none rejected at 100 Hz
    sample = ds[0]
    assert tuple(sample.images.shape) == (3, 3, 64, 160)
    assert int(sample.next.mask.sum()) >= 10
