"""The node over real DDS: bag_player -> depth_node -> bag_recorder, in subprocesses (own ROS_DOMAIN_ID).

One node process serves two phases (module fixture, ~40 s on 2 cores):
  A. the tiny toy bag played twice in a row (``--loop 2``: time jumps back) with IMU, use_sim_time;
  B. the same bag without the IMU topic (vision-only).
Each phase is recorded into its own bag with bag_recorder and decoded with rosbags.
"""

from __future__ import annotations

import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from dynadepth_core.data.schema import DEFAULT_TOPICS
from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag
from dynadepth_ros.output_eval import (
    GroundTruth,
    NodeOutputs,
    read_ground_truth,
    read_outputs,
    replay_outputs,
    score,
)
from dynadepth_ros.pipeline import (
    NODE_OUTPUT_TOPICS,
    node_command,
    player_command,
    recorder_command,
    rig_parameters,
    write_params_file,
)
from tests.conftest import REPO
from tests.proc_util import OutputCollector
from tests.ros.dds_env import private_ros_env

# One worker runs the whole module, so the module fixture (one node process) runs once.
pytestmark = [pytest.mark.dds, pytest.mark.xdist_group("node_dds")]

FRAMES = 16
WARMUP = 2
SPEC = ToyBagSpec(frames=FRAMES, width=128, height=64, camera_rate_hz=10.0, imu_rate_hz=100.0, seed=4)
NODE_PARAMS = {
    "checkpoint": "random",
    "estimator.random_preset": "cpu",
    "estimator.seed": 7,
    "input_width": 128,
    "input_height": 64,
    "precision": "fp32",
    "use_sim_time": True,
    "diagnostics_period_s": 0.25,
    # Reliable inputs and a frame queue: on a loaded CI machine a slow frame is processed late
    # instead of dropped, so the frame counts below test the node, not the machine's load.
    "frame_queue": 32,
    "qos.image.reliability": "reliable",
    "qos.image.depth": 32,
    "qos.camera_info.reliability": "reliable",
    "qos.imu.reliability": "reliable",
    "qos.gnss.reliability": "reliable",
    "estimator.align_window_s": 1.0,  # the toy bag is 1.6 s long (the default window is 2 s)
    # the untrained net's motion is arbitrary, so the filter's velocity can be far enough off that the
    # chi^2 gate rejects every GNSS speed of the ~6 fused frames; this module tests the plumbing
    "estimator.gnss_gate": 0.0,
}


@dataclass
class Run:
    """What the module fixture produced."""

    bag: Path
    params: dict[str, object]
    gt: GroundTruth
    with_imu: NodeOutputs
    without_imu: NodeOutputs
    node_log: str
    player_logs: list[str]


def _popen(cmd: list[str], env: dict[str, str], cwd: Path) -> OutputCollector:
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return OutputCollector(proc)


def _record_phase(env: dict[str, str], cwd: Path, out: Path, player_cmd: list[str]) -> tuple[NodeOutputs, str]:
    # --idle-stop: the recorder ends once the node has published everything (under use_sim_time the
    # node's timers, diagnostics included, stop with /clock), so a slow machine loses no last frame.
    rec = _popen(recorder_command(out, extra=["--idle-stop", "4"]), env, cwd)
    try:
        assert rec.wait_for(f"recording {len(NODE_OUTPUT_TOPICS)} topics", timeout=120), rec.text()
        player = subprocess.run([*player_cmd, "--wait-timeout", "120"], env=env, cwd=cwd, capture_output=True,
                                text=True, timeout=300)
        assert player.returncode == 0, player.stdout + player.stderr
        assert "no subscriber" not in player.stdout, player.stdout
        code = rec.finish(timeout=120)
    finally:
        if rec.proc.poll() is None:
            rec.proc.send_signal(signal.SIGINT)
            rec.finish(timeout=30)
    assert code == 0, rec.text()
    assert "bag_recorder: wrote" in rec.text(), rec.text()
    return read_outputs(out), player.stdout + player.stderr


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    tmp = tmp_path_factory.mktemp("dds")
    bag = write_toy_bag(tmp / "toy", SPEC)
    params = {**NODE_PARAMS, **rig_parameters(bag)}
    params_file = write_params_file(tmp / "params.yaml", params)
    env = private_ros_env()
    node = _popen(node_command(params_file), env, REPO)
    try:
        assert node.wait_for("depth_node started", timeout=120), node.text()
        inputs = [DEFAULT_TOPICS.image, DEFAULT_TOPICS.camera_info, DEFAULT_TOPICS.imu]
        play_a = player_command(bag, rate=0.4, loop=2, wait_topics=inputs)
        with_imu, log_a = _record_phase(env, REPO, tmp / "rec_imu", play_a)
        play_b = player_command(bag, rate=0.4, loop=1, topics=inputs[:2], wait_topics=inputs[:2])
        without_imu, log_b = _record_phase(env, REPO, tmp / "rec_no_imu", play_b)
    finally:
        node.proc.send_signal(signal.SIGINT)
        code = node.finish(timeout=30)
    assert code == 0, node.text()
    return Run(bag, params, read_ground_truth(bag), with_imu, without_imu, node.text(), [log_a, log_b])


def _published_fraction(outputs: NodeOutputs, stamps: list[int], times: int) -> float:
    counts = {s: outputs.depth_stamps.count(s) for s in stamps}
    return float(np.mean([min(counts[s], times) / times for s in stamps]))


def test_depth_per_frame_with_image_stamp_frame_and_encoding(run: Run) -> None:
    stamps = run.gt.image_stamps[WARMUP:]
    assert len(run.gt.image_stamps) == FRAMES
    # both loops: at least 90 % of the frames after warm-up, each loop
    assert _published_fraction(run.with_imu, stamps, times=2) >= 0.9, run.node_log
    assert run.with_imu.encodings == {"32FC1"}
    assert set(run.with_imu.frame_ids.values()) == {"camera_optical_frame"}
    assert set(run.with_imu.depth_stamps) <= set(run.gt.image_stamps)  # the input's stamps, nothing else
    depth = run.with_imu.depth[stamps[0]]
    assert depth.shape == (SPEC.height, SPEC.width)  # input resolution by default
    assert np.isfinite(depth).mean() > 0.99 and np.nanmin(depth) > 0


def test_odometry_covariances_are_symmetric_positive_definite(run: Run) -> None:
    assert len(run.with_imu.odom_all) >= 2 * (FRAMES - WARMUP)
    for _T, pose_cov, twist_cov in run.with_imu.odom_all:
        for flat in (pose_cov, twist_cov):
            cov = flat.reshape(6, 6)
            np.testing.assert_allclose(cov, cov.T, rtol=0, atol=1e-12 * max(1.0, np.abs(cov).max()))
            assert np.linalg.eigvalsh(cov).min() > 0


def test_time_jump_back_resets_filter_with_warning_and_keeps_publishing(run: Run) -> None:
    assert "bag_player: loop 2" in run.player_logs[0]
    assert "filter reset" in run.node_log and "backwards" in run.node_log, run.node_log
    second_loop = [s for s in run.gt.image_stamps[WARMUP:] if run.with_imu.depth_stamps.count(s) >= 2]
    assert len(second_loop) >= 0.9 * (FRAMES - WARMUP)
    assert int(run.with_imu.diagnostics["filter_resets"]) >= 1
    assert run.with_imu.diagnostics["vision_only"] == "false"  # fused again after the reset


def test_gnss_velocity_reaches_the_filter_over_dds(run: Run) -> None:
    """Phase A plays the toy bag's /gnss/velocity (remapped onto the node's gnss/velocity): speed updates."""
    diag = run.with_imu.diagnostics
    assert int(diag["estimator_gnss_in"]) > 0 and int(diag["estimator_gnss_rejected"]) == 0, diag
    assert int(diag["estimator_gnss_updates"]) > 0, diag
    # the online factors on the pose net's sigma are published too (six positive numbers)
    assert all(float(x) > 0 for x in diag["pose_noise_std_scale"].split()) and \
        len(diag["pose_noise_std_scale"].split()) == 6, diag
    # online_scale: off for the shipped gnss model (auto), so the published depth is the net's
    assert float(diag["depth_scale"]) == 1.0 and diag["depth_scale_windows"] == "0 used, 0 rejected", diag
    # nets_ahead: frames whose networks ran while they waited for IMU coverage, a part of those processed
    assert 0 <= int(diag["estimator_frames_nets_ahead"]) <= int(diag["estimator_frames_processed"]), diag


def test_use_sim_time_stamps_diagnostics_with_bag_time(run: Run) -> None:
    t0, t1 = run.gt.image_stamps[0], run.gt.image_stamps[-1]
    assert run.with_imu.diagnostics_stamps, "no /diagnostics recorded"
    stamps = run.with_imu.diagnostics_stamps
    outside = [s for s in stamps if not t0 - 1_000_000_000 <= s <= t1 + 1_000_000_000]
    assert not outside, f"diagnostics not in bag time [{t0}, {t1}]: {outside} of {stamps}\n{run.node_log[-3000:]}"


def test_stream_without_imu_publishes_depth_and_reports_vision_only(run: Run) -> None:
    stamps = run.gt.image_stamps[WARMUP:]
    assert _published_fraction(run.without_imu, stamps, times=1) >= 0.9
    diag = run.without_imu.diagnostics
    assert diag["vision_only"] == "true", diag
    assert int(diag["frames_vision_only"]) >= FRAMES - WARMUP


def test_recorded_depth_scores_like_replay(run: Run, tmp_path: Path) -> None:
    """The node over DDS and `dynadepth replay` offline give the same depth metrics (within 1e-3)."""
    replayed = replay_outputs(run.bag, tmp_path / "replay", run.params)
    common = sorted(set(run.with_imu.depth) & set(replayed.depth) & set(run.gt.depth))
    assert len(common) >= 0.9 * FRAMES
    node_scores = score(run.with_imu, run.gt, common)
    replay_scores = score(replayed, run.gt, common)
    assert node_scores["frames_scored"] == replay_scores["frames_scored"] == len(common)
    for key in ("abs_rel_metric", "abs_rel_median_scaled", "scale_ratio_mean"):
        assert node_scores[key] == pytest.approx(replay_scores[key], abs=1e-3), key
