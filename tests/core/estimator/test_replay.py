"""`dynadepth replay` on a tiny generated bag: topics, counts, message contents, determinism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.cli.main import main
from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.bag_writer import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    IMU,
    TF_MESSAGE,
    BagWriter,
    camera_info_msg,
    compressed_image_msg,
    image_msg,
    imu_msg,
    tf_static_msg,
)
from dynadepth_core.data.convert import camera_info_K, depth_msg_to_m, odometry_msg_arrays
from tests.core.estimator.sim import K_TEST, T_CB, inv, simulate

N_FRAMES = 5


def textured(k: int, h: int = 64, w: int = 128) -> np.ndarray:
    """A deterministic textured image that shifts with the frame index."""
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([(xx * 7 + k * 3) % 256, (yy * 11 + xx * 2) % 256, (xx * yy + 5 * k) % 256], -1)
    return img.astype(np.uint8)


def write_bag(path: Path, with_tf: bool = True, compressed: bool = False) -> Path:
    sim = simulate(n_frames=N_FRAMES)
    with BagWriter(path) as bag:
        t0 = int(sim.imu_ns[0])
        if with_tf:
            tf = tf_static_msg([(t0, "base_link", "imu_link", np.eye(4)),
                                (t0, "base_link", "camera_optical_frame", inv(T_CB))])
            bag.write("/tf_static", TF_MESSAGE, t0, tf)
        events = [(int(t), 0, i) for i, t in enumerate(sim.imu_ns)] + [(int(t), 1, k) for k, t in
                                                                       enumerate(sim.frame_ns)]
        for t, kind, i in sorted(events):
            if kind == 0:
                bag.write("/imu/data", IMU, t, imu_msg(t, "imu_link", sim.gyro[i], sim.accel[i]))
            else:
                bag.write("/camera/camera_info", CAMERA_INFO, t,
                          camera_info_msg(t, "camera_optical_frame", K_TEST, 128, 64))
                if compressed:
                    bag.write("/camera/image_raw/compressed", COMPRESSED_IMAGE, t,
                              compressed_image_msg(t, "camera_optical_frame", textured(i), fmt="png"))
                else:
                    bag.write("/camera/image_raw", IMAGE, t, image_msg(t, "camera_optical_frame", textured(i)))
    return path


def read_all(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with BagReader(path) as reader:
        topics = list(reader.topics())
        for topic, stamp, msg in reader.messages(topics):
            out.setdefault(topic, []).append((stamp, msg))
    return out


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    tmp = tmp_path_factory.mktemp("replay")
    bag = write_bag(tmp / "in")
    argv = ["replay", "--bag", str(bag), "--checkpoint", "random", "--input-size", "64", "128",
            "--precision", "fp32", "--no-progress"]
    assert main([*argv, "--out", str(tmp / "a")]) == 0
    assert main([*argv, "--out", str(tmp / "b")]) == 0
    return bag, tmp / "a", tmp / "b"


def test_replay_writes_the_node_topics(replayed: tuple[Path, Path, Path], capsys: pytest.CaptureFixture) -> None:
    _, a, _ = replayed
    out = read_all(a)
    counts = {t: len(v) for t, v in out.items()}
    assert counts == {"/depth_node/depth": N_FRAMES, "/depth_node/depth/camera_info": N_FRAMES,
                      "/depth_node/odometry": N_FRAMES, "/depth_node/ego_motion": N_FRAMES - 1}
    sim = simulate(n_frames=N_FRAMES)
    assert [s for s, _ in out["/depth_node/depth"]] == sim.frame_ns.tolist()
    _, msg = out["/depth_node/depth"][0]
    assert msg.encoding == "32FC1" and msg.header.frame_id == "camera_optical_frame"
    depth = depth_msg_to_m(msg)
    assert depth.shape == (64, 128) and np.isfinite(depth).all() and (depth > 0).all()
    np.testing.assert_allclose(camera_info_K(out["/depth_node/depth/camera_info"][0][1]), K_TEST)
    for _, odom in out["/depth_node/odometry"]:
        assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_link"
        _, T, _, _ = odometry_msg_arrays(odom)
        assert np.isfinite(T).all()
        for cov in (odom.pose.covariance, odom.twist.covariance):
            c = np.asarray(cov).reshape(6, 6)
            np.testing.assert_allclose(c, c.T, atol=1e-12)
            assert np.linalg.eigvalsh(c).min() > 0
    ego = out["/depth_node/ego_motion"][0][1]
    assert ego.header.frame_id == "camera_optical_frame"


def test_replay_is_deterministic(replayed: tuple[Path, Path, Path]) -> None:
    _, a, b = replayed
    ra, rb = read_all(a), read_all(b)
    assert ra.keys() == rb.keys()
    for topic in ra:
        for (sa, ma), (sb, mb) in zip(ra[topic], rb[topic], strict=True):
            assert sa == sb
            if topic.endswith("/depth"):
                np.testing.assert_array_equal(np.asarray(ma.data), np.asarray(mb.data))
            elif topic.endswith("odometry"):
                np.testing.assert_array_equal(ma.pose.covariance, mb.pose.covariance)
                assert ma.pose.pose.position.x == mb.pose.pose.position.x


def test_replay_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bag = write_bag(tmp_path / "notf", with_tf=False, compressed=True)
    rc = main(["replay", "--bag", str(bag), "--out", str(tmp_path / "o"), "--checkpoint", "random",
               "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "has no /tf_static" in err and "--rig" in err
    bad_cfg = tmp_path / "bad.yaml"
    bad_cfg.write_text("vg_int: static\n")
    assert main(["replay", "--bag", str(bag), "--out", str(tmp_path / "o"), "--config", str(bad_cfg)]) == 2
    assert "unknown estimator option(s) ['vg_int']" in capsys.readouterr().err
    cfg = tmp_path / "est.yaml"
    cfg.write_text("checkpoint: random\ninput_size: [64, 128]\nmax_output_depth_m: 1.0\n")
    # compressed images, no IMU, a config file, --max-frames
    rc = main(["replay", "--bag", str(bag), "--out", str(tmp_path / "o2"), "--config", str(cfg),
               "--no-imu", "--max-frames", "3", "--no-progress"])
    assert rc == 0
    out = read_all(tmp_path / "o2")
    counts = {t: len(v) for t, v in out.items()}
    assert counts["/depth_node/depth"] == 3 and counts["/depth_node/ego_motion"] == 2
    assert np.isnan(depth_msg_to_m(out["/depth_node/depth"][0][1])).all()  # all beyond 1 m: invalid
    assert main(["replay", "--bag", str(bag), "--out", str(tmp_path / "o2"), "--checkpoint", "random"]) == 2
    assert "exists" in capsys.readouterr().err


def test_replay_backend_option_gives_the_same_depth(replayed: tuple[Path, Path, Path], tmp_path: Path) -> None:
    """--backend eager (the baseline) against the default (auto: ONNX Runtime for fp32 on the CPU)."""
    bag, a, _ = replayed
    argv = ["replay", "--bag", str(bag), "--checkpoint", "random", "--input-size", "64", "128",
            "--precision", "fp32", "--backend", "eager", "--no-progress", "--out", str(tmp_path / "eager")]
    assert main(argv) == 0
    fast, base = read_all(a)["/depth_node/depth"], read_all(tmp_path / "eager")["/depth_node/depth"]
    assert len(fast) == len(base) == N_FRAMES
    for (_, mf), (_, mb) in zip(fast, base, strict=True):
        df, db = depth_msg_to_m(mf), depth_msg_to_m(mb)
        assert float(np.mean(np.abs(df - db) / db)) < 1e-4
