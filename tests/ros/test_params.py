"""Node parameters: the YAML documents every declared key, round-trips, and model parameters change at run time."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu
from std_msgs.msg import Header

from dynadepth_ros import conversions as conv
from dynadepth_ros.errors import ParameterError
from dynadepth_ros.params import (
    PARAMETERS,
    SPECS,
    extrinsics_matrix,
    flatten_yaml_parameters,
    parameters_to_yaml_dict,
    params_from_values,
    read_parameters,
)
from tests.conftest import REPO

CONFIG = REPO / "config" / "depth_node.yaml"
SMALL = ["-p", "checkpoint:=random", "-p", "input_width:=128", "-p", "input_height:=64", "-p", "precision:=fp32"]


def _node(args: list[str]) -> tuple[object, rclpy.Context]:
    from dynadepth_ros.depth_node import DepthNode

    context = rclpy.Context()
    rclpy.init(args=["--ros-args", *args], context=context)
    return DepthNode(context=context, inference_thread=False), context  # the tests call work_once


def test_yaml_documents_every_parameter_with_its_default() -> None:
    text = CONFIG.read_text()
    flat = flatten_yaml_parameters(yaml.safe_load(text))
    assert set(flat) - {"use_sim_time"} == set(SPECS)
    for spec in PARAMETERS:
        assert flat[spec.name] == spec.default, spec.name
    # every key line is preceded by a comment line (at its indentation or a wrapped continuation)
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if re.match(r"^\s+\w[\w.]*:", line) and "ros__parameters" not in line:
            assert lines[i - 1].lstrip().startswith("#"), f"key without a comment: {line!r}"


def test_yaml_round_trip_through_the_node(tmp_path: Path) -> None:
    data = yaml.safe_load(CONFIG.read_text())
    params = data["depth_node"]["ros__parameters"]
    params.update({"checkpoint": "random", "input_width": 128, "input_height": 64, "odom_frame": "my_odom"})
    params["qos"]["imu"]["depth"] = 321
    params["T_cam_imu"] = [0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]
    first = tmp_path / "first.yaml"
    first.write_text(yaml.safe_dump(data))
    node, context = _node(["--params-file", str(first)])
    try:
        dumped = parameters_to_yaml_dict(node)  # type: ignore[arg-type]
        assert node.params.estimator.T_cb[:3, 3].tolist() == [0.1, 0.2, 0.3]  # type: ignore[attr-defined]
    finally:
        node.destroy_node()  # type: ignore[attr-defined]
        rclpy.shutdown(context=context)
    assert flatten_yaml_parameters(dumped) == {k: v for k, v in flatten_yaml_parameters(data).items()
                                               if k != "use_sim_time"}
    second = tmp_path / "second.yaml"
    second.write_text(yaml.safe_dump(dumped))
    node, context = _node(["--params-file", str(second)])
    try:
        assert node.get_parameter("odom_frame").value == "my_odom"  # type: ignore[attr-defined]
        assert node.get_parameter("qos.imu.depth").value == 321  # type: ignore[attr-defined]
        assert parameters_to_yaml_dict(node) == dumped  # type: ignore[arg-type]
    finally:
        node.destroy_node()  # type: ignore[attr-defined]
        rclpy.shutdown(context=context)


def test_bad_values_are_rejected_with_clear_messages() -> None:
    with pytest.raises(ParameterError, match="device = 'tpu' is not one of"):
        params_from_values({"device": "tpu"})
    with pytest.raises(ParameterError, match="set both input_width and input_height"):
        params_from_values({"input_width": 128})
    with pytest.raises(ParameterError, match="T_cam_imu needs 16 values"):
        params_from_values({"T_cam_imu": [1.0, 2.0, 3.0]})
    with pytest.raises(ParameterError, match=r"quaternion .* has norm 2\.0000"):
        extrinsics_matrix([0, 0, 0, 0, 0, 0, 2.0])
    with pytest.raises(ParameterError, match="unknown depth_node parameter"):
        params_from_values({"input_widht": 128})
    T = extrinsics_matrix([1.0, 2.0, 3.0, 0.0, 0.0, np.sin(0.25), np.cos(0.25)])
    assert T is not None
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [np.cos(0.5), np.sin(0.5), 0], atol=1e-12)


def _feed_frames(node: object, k0: int, n: int, width: int = 128, height: int = 64) -> list[object]:
    rng = np.random.default_rng(k0)
    K = np.array([[0.6 * width, 0, (width - 1) / 2], [0, 0.6 * width, (height - 1) / 2], [0, 0, 1]])
    node._on_camera_info(conv.K_to_camera_info(K, width, height, Header(frame_id="cam")))  # type: ignore[attr-defined]
    results: list[object] = []
    for k in range(k0, k0 + n):
        t_ns = 1_000_000_000 + k * 100_000_000
        for i in range(11):
            imu = Imu()
            imu.header.stamp = conv.ns_to_stamp(t_ns - 50_000_000 + i * 10_000_000)
            imu.linear_acceleration.y = -9.81
            node._on_imu(imu)  # type: ignore[attr-defined]
        rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        node._on_image(conv.rgb_to_image(rgb, Header(stamp=conv.ns_to_stamp(t_ns), frame_id="cam")))  # type: ignore[attr-defined]
        results += node.work_once()  # type: ignore[attr-defined]
    return results


def test_input_size_and_checkpoint_change_by_parameter(tmp_path: Path) -> None:
    from dynadepth_core.nets import build_model, preset_config
    from dynadepth_core.training.checkpoint import save_checkpoint

    node, context = _node(SMALL)
    try:
        assert node._estimator.input_size == (64, 128)  # type: ignore[attr-defined]
        first = _feed_frames(node, 0, 2)
        assert len(first) == 2 and first[-1].depth.shape == (64, 128)  # type: ignore[attr-defined]
        result = node.set_parameters([Parameter("input_width", value=96), Parameter("input_height", value=64)])  # type: ignore[attr-defined]
        assert all(r.successful for r in result)
        after = _feed_frames(node, 2, 2)
        assert node._estimator.input_size == (64, 96)  # type: ignore[attr-defined]
        assert after[-1].depth.shape == (64, 128)  # still the input image's resolution
        # a checkpoint file replaces the random model
        ckpt = tmp_path / "tiny.pt"
        save_checkpoint(ckpt, build_model(preset_config("cpu", height=64, width=128)))
        result = node.set_parameters([Parameter("checkpoint", value=str(ckpt))])  # type: ignore[attr-defined]
        assert all(r.successful for r in result)
        _feed_frames(node, 4, 1)
        assert node.model_description == str(ckpt)  # type: ignore[attr-defined]
        # a missing file or an unknown choice is refused and the node keeps running
        bad = node.set_parameters([Parameter("checkpoint", value=str(tmp_path / "missing.pt"))])  # type: ignore[attr-defined]
        assert not bad[0].successful and "does not exist" in bad[0].reason
        bad = node.set_parameters([Parameter("precision", value="int4")])  # type: ignore[attr-defined]
        assert not bad[0].successful
        # read-only parameters cannot change at run time
        ro = node.set_parameters([Parameter("odom_frame", value="x")])  # type: ignore[attr-defined]
        assert not ro[0].successful
        assert len(_feed_frames(node, 5, 1)) == 1
    finally:
        node.destroy_node()  # type: ignore[attr-defined]
        rclpy.shutdown(context=context)


def test_bad_messages_are_counted_and_never_raise() -> None:
    node, context = _node(SMALL)
    warnings: list[str] = []
    node.bad._warn = warnings.append  # type: ignore[attr-defined]
    try:
        bad = conv.rgb_to_image(np.zeros((4, 4, 3), np.uint8), Header(frame_id="cam"))
        bad.step = 2
        for _ in range(3):
            node._on_image(bad)  # type: ignore[attr-defined]
            node.work_once()  # type: ignore[attr-defined]
        imu = Imu()
        imu.angular_velocity.x = float("nan")
        node._on_imu(imu)  # type: ignore[attr-defined]
        counts = node.bad.counts  # type: ignore[attr-defined]
        assert counts["image"] == 3 and counts["imu"] == 1
        assert len([w for w in warnings if w.startswith("[image]")]) == 1  # rate-limited: one per kind
        assert len(_feed_frames(node, 0, 2)) == 2  # and the node still works
    finally:
        node.destroy_node()  # type: ignore[attr-defined]
        rclpy.shutdown(context=context)


def test_bad_parameter_at_start_is_one_line_and_exit_2() -> None:
    import subprocess
    import sys

    from tests.conftest import make_ros_env

    proc = subprocess.run(  # the descriptor's range: multiples of 32
        [sys.executable, "-m", "dynadepth_ros.depth_node", "--ros-args", "-p", "checkpoint:=random",
         "-p", "input_width:=100"],
        env=make_ros_env(), capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "not a valid step" in proc.stderr and "input_width" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_parameter_types_and_choices_are_refused_at_declaration() -> None:
    from rclpy.exceptions import ParameterException

    from dynadepth_core.errors import DynaDepthError
    from dynadepth_ros.depth_node import DepthNode

    for arg in ("input_height:=abc", "device:=tpu"):
        context = rclpy.Context()
        rclpy.init(args=["--ros-args", "-p", "checkpoint:=random", "-p", arg], context=context)
        try:
            with pytest.raises((ParameterException, DynaDepthError), match=r"INTEGER|not one of"):
                DepthNode(context=context)
        finally:
            rclpy.shutdown(context=context)


def test_filter_and_gnss_parameters_map_onto_the_estimator() -> None:
    """0 / -1 stand for the estimator's None ('off' / 'the same'); the GNSS offset is in seconds."""
    cfg = params_from_values({}).estimator
    assert cfg.nis_gate is None and cfg.nonholonomic_std is None and cfg.use_gnss
    assert cfg.gnss_gate == pytest.approx(10.83) and cfg.align_fix_scale == 1.0
    assert cfg.gnss_nonholonomic_vertical_std is None and cfg.nonholonomic_vertical_std is None
    cfg = params_from_values({
        "estimator.nis_gate": 22.46, "estimator.align_fix_scale": 0.0, "estimator.align_window_s": 1.5,
        "estimator.gnss_gate": 0.0, "estimator.gnss_time_offset_s": 0.037, "estimator.gnss_unmodelled_accel": -1.0,
        "estimator.nonholonomic_std": 0.1, "estimator.pose_scale_std": 0.05, "estimator.use_gnss": False,
        "estimator.gnss_nonholonomic_vertical_std": 0.04, "estimator.nonholonomic_vertical_std": 0.08,
    }).estimator
    assert cfg.nis_gate == 22.46 and cfg.align_fix_scale is None and cfg.align_window_s == 1.5
    assert cfg.gnss_gate is None and cfg.gnss_time_offset_ns == 37_000_000 and cfg.gnss_unmodelled_accel is None
    assert cfg.nonholonomic_std == 0.1 and cfg.pose_scale_std == 0.05 and not cfg.use_gnss
    assert cfg.gnss_nonholonomic_vertical_std == 0.04 and cfg.nonholonomic_vertical_std == 0.08


def test_a_float_parameter_takes_an_integer_and_refuses_a_non_number() -> None:
    """``-p imu_batch_s:=0`` (an integer where a float is declared) used to stop the node with rclpy's
    type error; it is taken as 0.0 now. A non-number is a one-line error naming the parameter, at
    declaration and as a run-time change, and the float range still holds for integers."""
    from dynadepth_ros.depth_node import DepthNode

    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "-p", "checkpoint:=random", "-p", "imu_batch_s:=0",
                     "-p", "estimator.nonholonomic_std:=1"], context=context)
    try:
        node = DepthNode(context=context)
        try:
            params = read_parameters(node)
            assert params.imu_batch_s == 0.0 and isinstance(params.imu_batch_s, float)
            assert params.estimator.nonholonomic_std == 1.0
            result = node.set_parameters([Parameter("estimator.nonholonomic_std", value="fast")])[0]
            assert not result.successful and "estimator.nonholonomic_std must be a number" in result.reason
            assert node.get_parameter("estimator.nonholonomic_std").value == 1
            assert node.set_parameters([Parameter("estimator.nonholonomic_std", value=0)])[0].successful
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    with pytest.raises(ParameterError, match="imu_batch_s must be a number"):
        params_from_values({"imu_batch_s": "abc"})
    ranged = next(spec for spec in PARAMETERS if isinstance(spec.default, float) and spec.float_range is not None)
    with pytest.raises(ParameterError, match=f"{ranged.name} = .* outside its range"):
        params_from_values({ranged.name: int(ranged.float_range[1]) + 1})
