"""bag_player and bag_recorder over real DDS: the CDR bytes arrive unchanged, /clock, atomic bags, clean errors."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.schema import DEFAULT_TOPICS
from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag
from dynadepth_ros.pipeline import player_command, recorder_command
from tests.conftest import REPO
from tests.proc_util import OutputCollector
from tests.ros.dds_env import private_ros_env

pytestmark = pytest.mark.dds

TOPICS = [DEFAULT_TOPICS.image, DEFAULT_TOPICS.camera_info, DEFAULT_TOPICS.imu]


def _raw(bag: Path, topics: list[str]) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {t: [] for t in topics}
    with BagReader(bag) as reader:
        for topic, _ns, _type, raw in reader.raw_messages([t for t in topics if t in reader.topics()]):
            out[topic].append(bytes(raw))
    return out


def test_sqlite3_bag_replays_byte_identical_into_an_mcap_recording(tmp_path: Path) -> None:
    bag = write_toy_bag(tmp_path / "toy", ToyBagSpec(frames=6, width=32, height=32, storage="sqlite3"))
    env = private_ros_env()
    # --idle-stop: the recorder ends by itself once the stream stopped (no race with a SIGINT)
    rec_proc = subprocess.Popen(
        recorder_command(tmp_path / "rec", [*TOPICS, "/clock"], extra=["--idle-stop", "3"]), env=env, cwd=REPO,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    rec = OutputCollector(rec_proc)
    player = OutputCollector(subprocess.Popen(
        player_command(bag, rate=2.0, wait_topics=[*TOPICS, "/clock"], extra=["--wait-timeout", "120"]),
        env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    ))
    try:
        assert player.finish(timeout=180) == 0, player.text()
        assert "no subscriber" not in player.text(), player.text()
        assert rec.finish(timeout=60) == 0, rec.text()
    finally:
        if rec_proc.poll() is None:
            rec_proc.send_signal(signal.SIGINT)
            rec.finish(timeout=30)
    assert "skipping /tf_static" in player.text()  # tf2_msgs is not in the wheel set: skipped, said once
    played, recorded = _raw(bag, TOPICS), _raw(tmp_path / "rec", TOPICS)
    for topic in TOPICS:
        assert len(recorded[topic]) == len(played[topic]), topic
        for got, sent in zip(recorded[topic], played[topic]):
            # same bytes, same order; RTPS may pad the payload to a multiple of 4 at the end
            assert got[: len(sent)] == sent, topic
            assert len(got) - len(sent) < 4 and not any(got[len(sent):]), topic
    assert (tmp_path / "rec" / "metadata.yaml").is_file()
    assert not list(tmp_path.glob(".rec.partial-*"))  # the temp dir is gone (atomic rename)
    with BagReader(tmp_path / "rec") as reader:
        start, end = BagReader(bag).open().start_end_ns()
        clocks = [reader.deserialize(raw, t).clock for _, _, t, raw in reader.raw_messages(["/clock"])]
    stamps = [c.sec * 1_000_000_000 + c.nanosec for c in clocks]
    assert len(stamps) >= 5 and stamps == sorted(stamps)
    assert start <= stamps[0] and stamps[-1] <= end  # bag time


def test_recorder_refuses_existing_output_and_player_reports_missing_bag(tmp_path: Path) -> None:
    (tmp_path / "exists").mkdir()
    env = private_ros_env()
    proc = subprocess.run(
        [sys.executable, "-m", "dynadepth_ros.bag_recorder", "--out", str(tmp_path / "exists"), "/x"],
        env=env, capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "exists already" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run(player_command(tmp_path / "nope"), env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "bag_player: error:" in proc.stderr and str(tmp_path / "nope") in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("rate", ["0", "-1"])
def test_player_rejects_bad_rate(tmp_path: Path, rate: str) -> None:
    bag = write_toy_bag(tmp_path / "toy", ToyBagSpec(frames=2, width=32, height=32))
    proc = subprocess.run(
        [*player_command(bag), "--rate", rate], env=private_ros_env(), capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "--rate must be > 0" in proc.stderr
