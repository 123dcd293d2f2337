"""`dynadepth euroc2bag` on the real EuRoC sample (../shared/data/real/euroc_10frames), and damaged copies."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from dynadepth_core.cli.main import main
from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.convert import (
    camera_info_K,
    image_array,
    imu_msg_arrays,
    odometry_msg_arrays,
    tf_static_to_transforms,
)
from dynadepth_core.data.euroc.converter import EurocOptions, convert_asl
from dynadepth_core.data.euroc.errors import EurocError
from dynadepth_core.data.topic_mapping import detect_mapping
from tests.real_data import real_folder


@pytest.fixture(scope="module")
def euroc_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, object]:
    src = real_folder("euroc_10frames")
    out = tmp_path_factory.mktemp("euroc") / "bag"
    summary = convert_asl(EurocOptions(asl_dir=src, out_dir=out, stereo=True, progress=False))
    return src, out, summary


def _sensor(src: Path, name: str) -> dict:
    return yaml.safe_load((src / name / "sensor.yaml").read_text())


def test_topics_counts_and_summary(euroc_bag: tuple[Path, Path, object]) -> None:
    _, out, summary = euroc_bag
    with BagReader(out) as r:
        topics = r.topics()
    counts = {t: n for t, (_, n) in topics.items()}
    assert counts == {"/cam0/image_raw": 10, "/cam0/camera_info": 10, "/cam1/image_raw": 10,
                      "/cam1/camera_info": 10, "/imu0": 91, "/ground_truth/odom": 999, "/tf_static": 1}
    text = summary.format()  # type: ignore[attr-defined]
    assert "cam0: 10 frames" in text and "91 samples at 200.0 Hz" in text and "covering 0 of the cam0" in text
    assert detect_mapping(topics).name == "euroc"  # type: ignore[union-attr]


def test_images_are_mono8_with_csv_stamps_and_distorted_camera_info(euroc_bag: tuple[Path, Path, object]) -> None:
    import cv2

    src, out, _ = euroc_bag
    cal = _sensor(src, "cam0")
    with BagReader(out) as r:
        msgs = list(r.messages(["/cam0/image_raw", "/cam0/camera_info"]))
    images = [(s, m) for t, s, m in msgs if t == "/cam0/image_raw"]
    infos = [m for t, _, m in msgs if t == "/cam0/camera_info"]
    stamps = [int(line.split(",")[0]) for line in (src / "cam0" / "data.csv").read_text().splitlines()[1:]]
    assert [s for s, _ in images] == stamps
    stamp, img = images[3]
    assert (img.encoding, img.width, img.height, img.header.frame_id) == ("mono8", 752, 480, "cam0_optical_frame")
    png = cv2.imread(str(src / "cam0" / "data" / f"{stamp}.png"), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(image_array(img)[..., 0], png)  # lossless, the camera's own bytes
    info = infos[0]
    fu, fv, cu, cv = cal["intrinsics"]
    np.testing.assert_allclose(camera_info_K(info), [[fu, 0, cu], [0, fv, cv], [0, 0, 1]])
    assert info.distortion_model == "plumb_bob" and (info.width, info.height) == (752, 480)
    np.testing.assert_allclose(info.d, [*cal["distortion_coefficients"], 0.0])
    P = np.asarray(info.p).reshape(3, 4)
    assert 0 < P[0, 0] < fu and P[0, 0] > 0.5 * fu  # alpha-0 pinhole: zoomed in, same order as K
    assert 0 < P[0, 2] < 752 and 0 < P[1, 2] < 480


def test_imu_tf_static_and_ground_truth(euroc_bag: tuple[Path, Path, object]) -> None:
    src, out, _ = euroc_bag
    with BagReader(out) as r:
        imu = [imu_msg_arrays(m) for _, _, m in r.messages(["/imu0"])]
        tf = [x for _, _, m in r.messages(["/tf_static"]) for x in tf_static_to_transforms(m)]
        odom = [odometry_msg_arrays(m) for _, _, m in r.messages(["/ground_truth/odom"])]
    row = [float(v) for v in (src / "imu0" / "data.csv").read_text().splitlines()[1].split(",")]
    assert imu[0][0] == int(row[0])
    np.testing.assert_allclose(np.concatenate(imu[0][1:]), row[1:7])
    assert np.median(np.diff([s for s, _, _ in imu])) == pytest.approx(5e6, rel=0.01)  # 200 Hz native
    by_child = {child: (parent, T) for parent, child, T in tf}
    T_bs = np.asarray(_sensor(src, "cam1")["T_BS"]["data"]).reshape(4, 4)
    parent, T = by_child["cam1_optical_frame"]
    assert parent == "base_link"
    np.testing.assert_allclose(T, T_bs, atol=1e-6)
    assert set(by_child) == {"imu_link", "cam0_optical_frame", "cam1_optical_frame"}
    gt = [float(v) for v in (src / "state_groundtruth_estimate0" / "data.csv").read_text().splitlines()[1].split(",")]
    stamp, T_ob, v_lin, v_ang = odom[0]
    assert stamp == int(gt[0])
    np.testing.assert_allclose(T_ob[:3, 3], gt[1:4])
    q = np.asarray(gt[4:8]) / np.linalg.norm(gt[4:8])  # w x y z, T_BS of the ground truth is identity
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(T_ob[:3, :3], R, atol=1e-9)
    np.testing.assert_allclose(R @ v_lin, gt[8:11], atol=1e-9)  # twist in base_link axes
    assert np.all(np.abs(v_ang) < 5.0)  # from orientation differences: a drone's rates, not noise blow-ups


def test_damaged_copy_counts_missing_and_garbled(tmp_path: Path) -> None:
    src = tmp_path / "mav0"
    shutil.copytree(real_folder("euroc_10frames"), src)
    shutil.rmtree(src / "state_groundtruth_estimate0")
    next(iter(sorted((src / "cam0" / "data").glob("*.png")))).unlink()
    (sorted((src / "cam0" / "data").glob("*.png"))[-1]).write_bytes(b"not a png")
    lines = (src / "imu0" / "data.csv").read_text().splitlines()
    lines[5] = "garbage,row"
    lines.insert(8, lines[7])  # a duplicated stamp
    (src / "imu0" / "data.csv").write_text("\n".join(lines) + "\n")
    summary = convert_asl(EurocOptions(asl_dir=tmp_path, out_dir=tmp_path / "bag", progress=False))
    assert summary.frames == {"cam0": 8}
    assert summary.skipped["cam0: missing or unreadable png"] == 2
    assert summary.skipped["imu0: malformed row"] == 1 and summary.skipped["imu0: non-monotonic timestamp"] == 1
    assert summary.imu_samples == 90 and summary.gt_poses == 0
    assert "skipped:" in summary.format()
    with BagReader(tmp_path / "bag") as r:
        assert "/ground_truth/odom" not in r.topics()


def test_unusable_input_is_one_line_and_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "asl"
    shutil.copytree(real_folder("euroc_10frames"), src)
    (src / "cam0" / "sensor.yaml").write_text("intrinsics: [1, 2]\nresolution: [752, 480]\nT_BS: [1, 0]\n")
    rc = main(["euroc2bag", "--asl", str(src), "--out", str(tmp_path / "bag"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "sensor.yaml" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bag").exists()
    with pytest.raises(EurocError, match="no cam0/ and imu0/"):
        convert_asl(EurocOptions(asl_dir=tmp_path, out_dir=tmp_path / "b2", progress=False))
    shutil.rmtree(src / "cam1")
    with pytest.raises(EurocError, match="drop --stereo"):
        convert_asl(EurocOptions(asl_dir=src, out_dir=tmp_path / "b3", stereo=True, progress=False))


def test_sqlite3_storage_and_inspect_accepts_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = real_folder("euroc_10frames")
    out = tmp_path / "bag"
    assert main(["euroc2bag", "--asl", str(src), "--out", str(out), "--storage", "sqlite3", "--no-progress"]) == 0
    assert list(out.glob("*.db3"))
    assert main(["inspect", str(out)]) == 0
    text = capsys.readouterr()
    assert "reading with topic mapping 'euroc'" in text.err
    assert "9/9 intervals and 8/8 triplets accepted" in text.out


def test_replay_runs_on_the_converted_bag_with_the_pinhole_camera_info(
    euroc_bag: tuple[Path, Path, object], tmp_path: Path
) -> None:
    from dynadepth_core.data.convert import depth_msg_to_m

    _, bag, _ = euroc_bag
    out = tmp_path / "replay"
    rc = main(["replay", "--bag", str(bag), "--out", str(out), "--checkpoint", "random", "--input-size", "64", "96",
               "--backend", "eager", "--precision", "fp32", "--no-progress"])
    assert rc == 0
    with BagReader(bag) as r:
        P = np.asarray(next(iter(r.messages(["/cam0/camera_info"])))[2].p).reshape(3, 4)
    with BagReader(out) as r:
        depth = [m for _, _, m in r.messages(["/depth_node/depth"])]
        info = [m for _, _, m in r.messages(["/depth_node/depth/camera_info"])]
    assert len(depth) == len(info) == 10  # every frame of the sample
    assert depth_msg_to_m(depth[-1]).shape == (480, 752)
    np.testing.assert_allclose(camera_info_K(info[-1]), P[:, :3])  # the undistorted (pinhole) image's K
    assert not np.any(info[-1].d)


def test_training_dataset_reads_undistorted_images_with_the_pinhole_K(euroc_bag: tuple[Path, Path, object]) -> None:
    import cv2

    from dynadepth_core.data.dataset import BagDataset, resize_K
    from dynadepth_core.geometry.undistort import Undistorter, calibration_from_arrays

    _, bag, _ = euroc_bag
    mapping = detect_mapping(["/cam0/image_raw", "/imu0"])
    assert mapping is not None
    ds = BagDataset(bag, 96, 160, topics=mapping.topics, frames=mapping.frames, with_gt=False)
    with BagReader(bag) as r:
        info = next(iter(r.messages(["/cam0/camera_info"])))[2]
        img = next(m for _, s, m in r.messages(["/cam0/image_raw"]) if s == int(ds[0].stamps_ns[1]))
    P = np.asarray(info.p).reshape(3, 4)
    sample = ds[0]
    np.testing.assert_allclose(sample.K.numpy(), resize_K(P[:, :3], (480, 752), (96, 160)), rtol=1e-5)
    grey = np.repeat(image_array(img), 3, axis=2)
    und, _ = Undistorter()(grey, calibration_from_arrays(camera_info_K(info), 752, 480, "plumb_bob", info.d, info.p))
    expected = cv2.resize(und, (160, 96), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    got = sample.images[1].permute(1, 2, 0).numpy()
    assert np.abs(got - expected).max() < 2e-2  # the undistorted frame, not the raw one
    raw = cv2.resize(grey, (160, 96), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    assert np.abs(got - raw).mean() > 5 * np.abs(got - expected).mean()
