"""Benchmark: depth_node end to end over DDS - frames/s and latency (image stamp -> depth received).

Usage: ``.venv/bin/python -m benchmarks.bench_node [--seconds 15] [--camera-hz 30] [--imu-hz 200]
[--configs cpu:fp32 cpu:auto paper:fp32 paper:auto] [--checkpoint PT] [--out out/bench/node.json]``

For each configuration (model preset : precision) the node runs as its own process (``python -m
dynadepth_ros.depth_node``, own ``ROS_DOMAIN_ID``, localhost discovery) with an untrained model of
that preset (``checkpoint: random``; the cost of a forward pass does not depend on the weights) or
``--checkpoint``. This process publishes camera frames (``rgb8`` at the preset's resolution, a
moving pattern, header stamp = wall clock now), CameraInfo and IMU at fixed rates faster than the
node can follow, and subscribes ``~/depth``:

* frames/s = depth images received per second after a warm-up (the node drops stale frames and
  always works on the newest, so this is its throughput);
* latency = receive time - header stamp of the depth (= the image's), p50 / p95, in ms;
* IMU (reliable on both sides, history 5000): messages the node reports received vs published
  (none may be lost).

Prints a table with the ratio of each optimised path to fp32 eager of the same preset, and writes
JSON atomically (``--out``). Targets (issue #9): paper preset >= 10 frames/s and p95 <= 150 ms, >= 2x
fp32 eager; CPU preset >= 25 frames/s.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.files import write_json_atomic

PRESET_SIZES = {"cpu": (96, 320), "paper": (192, 640)}


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _cores_used(marks: dict[str, tuple[float, float]]) -> float:
    if "start" not in marks or "end" not in marks:
        return float("nan")
    (t0, c0), (t1, c1) = marks["start"], marks["end"]
    return (c1 - c0) / (t1 - t0) if t1 > t0 else float("nan")


def _parse_param(text: str) -> tuple[str, Any]:
    """``name:=value`` (as ``ros2 run ... -p``) -> (name, value parsed as YAML)."""
    import yaml

    name, sep, value = text.partition(":=")
    if not sep or not name:
        raise SystemExit(f"bench_node: --param {text!r}: use name:=value, e.g. estimator.parallel_nets:=serial")
    return name, yaml.safe_load(value)


def _node_threads(log: str) -> int | None:
    """The node's torch thread count from its start-up line (``threads=N``)."""
    if "threads=" not in log:
        return None
    return int(log.split("threads=", 1)[1].split(" ", 1)[0])


def run_config(preset: str, precision: str, backend: str, args: argparse.Namespace, domain: int) -> dict[str, Any]:
    """Start a node for one configuration, drive it for ``args.seconds`` and measure."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image, Imu
    from std_msgs.msg import Header

    from dynadepth_ros import conversions as conv
    from dynadepth_ros.pipeline import isolated_ros_env, write_params_file
    from dynadepth_ros.proc_output import OutputCollector

    height, width = PRESET_SIZES[preset]
    params: dict[str, Any] = {
        "checkpoint": args.checkpoint or "random", "estimator.random_preset": preset, "precision": precision,
        **({"backend": backend} if backend else {}),
        "input_height": height if not args.checkpoint else 0, "input_width": width if not args.checkpoint else 0,
        "diagnostics_period_s": 1.0, "threads": args.threads,
        # reliable IMU end to end: a lost sample then means the node did not take it, not a dropped packet
        "qos.imu.reliability": "reliable", "qos.imu.depth": 5000,
        **dict(_parse_param(p) for p in args.param),
    }
    env = isolated_ros_env(domain)
    os.environ.update({k: v for k, v in env.items() if k.startswith(("ROS_", "RMW_", "AMENT"))})
    with tempfile.TemporaryDirectory() as tmp:
        params_file = write_params_file(Path(tmp) / "p.yaml", params)
        # the node's relative inputs (image, camera_info, imu) resolve to /image, /camera_info, /imu
        cmd = [sys.executable, "-m", "dynadepth_ros.depth_node", "--ros-args", "--params-file", str(params_file)]
        node_proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        node_out = OutputCollector(node_proc)
        if not node_out.wait_for("depth_node started", timeout=300):
            node_out.stop(timeout=10)
            raise RuntimeError("depth_node did not start:\n" + "".join(node_out.lines[-30:]))
        context = rclpy.Context()
        rclpy.init(context=context)
        node = Node("bench_node_driver", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        best_effort = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
        pub_img = node.create_publisher(Image, "/image", best_effort)
        pub_info = node.create_publisher(CameraInfo, "/camera_info", best_effort)
        pub_imu = node.create_publisher(Imu, "/imu", QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
        latencies: list[float] = []
        received: list[float] = []
        warm_until = [float("inf")]

        def on_depth(msg: Image) -> None:
            now = time.time_ns()
            if time.monotonic() >= warm_until[0]:
                latencies.append((now - conv.stamp_to_ns(msg.header.stamp)) * 1e-6)
                received.append(time.monotonic())

        node.create_subscription(Image, "/depth_node/depth", on_depth, 10)
        diag: dict[str, str] = {}

        def on_diag(msg: DiagnosticArray) -> None:
            for status in msg.status:
                diag.update({kv.key: kv.value for kv in status.values})

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        K = np.array([[0.6 * width, 0, width / 2], [0, 0.6 * width, height / 2], [0, 0, 1.0]])
        base = np.random.default_rng(0).integers(0, 256, (height, width * 2, 3), dtype=np.uint8)
        t_start = time.monotonic()
        while pub_img.get_subscription_count() == 0 and time.monotonic() - t_start < 30:
            executor.spin_once(timeout_sec=0.05)
        warm_until[0] = time.monotonic() + args.warmup
        t_end = warm_until[0] + args.seconds
        next_img = next_imu = time.monotonic()
        k = imu_sent = 0
        cpu_marks: dict[str, tuple[float, float]] = {}
        while time.monotonic() < t_end:
            now = time.monotonic()
            if "start" not in cpu_marks and now >= warm_until[0]:
                cpu_marks["start"] = (now, _process_cpu_s(node_proc.pid))
            if now >= next_imu:
                msg = Imu(header=Header(stamp=conv.ns_to_stamp(time.time_ns()), frame_id="imu_link"))
                msg.linear_acceleration.z = 9.81
                pub_imu.publish(msg)
                imu_sent += 1
                next_imu += 1.0 / args.imu_hz
            if now >= next_img:
                header = Header(stamp=conv.ns_to_stamp(time.time_ns()), frame_id="camera_optical_frame")
                shift = (k * 4) % width
                pub_info.publish(conv.K_to_camera_info(K, width, height, header))
                pub_img.publish(conv.rgb_to_image(np.ascontiguousarray(base[:, shift : shift + width]), header))
                k += 1
                next_img += 1.0 / args.camera_hz
            executor.spin_once(timeout_sec=max(0.0, min(next_img, next_imu) - time.monotonic()))
        cpu_marks["end"] = (time.monotonic(), _process_cpu_s(node_proc.pid))
        t_drain = time.monotonic() + 2.5  # the last frames and one diagnostics period
        while time.monotonic() < t_drain:
            executor.spin_once(timeout_sec=0.05)
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        node_out.stop(timeout=30)
    in_window = [t for t in received if t <= t_end]
    text = node_out.text()
    precision_used = text.split("precision=", 1)[1].split(" ", 1)[0] if "precision=" in text else precision
    backend_used = text.split("backend=", 1)[1].split(" ", 1)[0] if "backend=" in text else (backend or "?")
    return {
        "preset": preset, "precision": precision, "backend": backend, "precision_used": precision_used,
        "backend_used": backend_used, "torch_threads": _node_threads(text), "size": [height, width],
        "frames_per_s": len(in_window) / args.seconds,
        "latency_p50_ms": _percentile(latencies, 50), "latency_p95_ms": _percentile(latencies, 95),
        "frames_received": len(in_window), "camera_hz": args.camera_hz, "imu_hz": args.imu_hz,
        "imu_published": imu_sent, "imu_received_by_node": int(diag.get("imu_received", "0")),
        "frames_dropped_stale": int(diag.get("frames_dropped_stale", "0")),
        # frames whose networks ran while they waited for IMU coverage (nets_ahead), of those processed
        "frames_nets_ahead": int(diag.get("estimator_frames_nets_ahead", "0")),
        "frames_processed_by_node": int(diag.get("estimator_frames_processed", "0")),
        "nets_mean_ms": float(diag.get("nets_mean_ms", "nan")),
        # image received by the node -> depth published (queue wait + estimator + publishing)
        "node_processing_mean_ms": float(diag.get("processing_mean_ms", "nan")),
        "imu_ekf_mean_ms": float(diag.get("imu_ekf_mean_ms", "nan")),
        # CPU time of the node process over the measured window / wall time: 1.0 = one core busy
        "node_cores_used": _cores_used(cpu_marks),
    }


def main(argv: list[str] | None = None) -> int:
    """Run the configurations, print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0, help="measured seconds per configuration")
    parser.add_argument("--warmup", type=float, default=5.0, help="seconds before measuring (first inferences)")
    parser.add_argument("--camera-hz", type=float, default=30.0, help="camera rate published")
    parser.add_argument("--imu-hz", type=float, default=200.0, help="IMU rate published")
    parser.add_argument("--configs", nargs="+",
                        default=["cpu:fp32:eager", "cpu:auto", "paper:fp32:eager", "paper:auto"],
                        help="preset:precision[:backend] (precision fp32, bf16, auto, fp16 on CUDA; backend auto "
                        "(the node's default when left out), eager, jit, onnxruntime, compile); the baseline is "
                        "fp32:eager")
    parser.add_argument("--threads", type=int, default=0,
                        help="the node's torch threads (0 = its auto: cores - 1, at least 1)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="another node parameter for every configuration (repeatable), e.g. "
                        "estimator.parallel_nets:=serial")
    parser.add_argument("--checkpoint", default="", help="a real checkpoint instead of random weights")
    parser.add_argument("--out", type=Path, default=Path("out/bench/node.json"))
    args = parser.parse_args(argv)
    rows = []
    for i, config in enumerate(args.configs):
        preset, precision, backend = [*config.split(":"), ""][:3]  # no backend: the node's default (auto)
        print(f"bench_node: {preset} {precision} {backend} ...", flush=True)
        rows.append(run_config(preset, precision, backend, args, domain=150 + i))  # outside the tests' 20..119
    baseline = {r["preset"]: r["frames_per_s"] for r in rows if r["precision"] == "fp32" and r["backend"] == "eager"}
    print(f"\n{'preset':<7} {'size':<8} {'precision:backend':<24} {'frames/s':>9} {'p50 ms':>8} {'p95 ms':>8} "
          f"{'vs fp32':>8} {'nets ms':>8} {'node ms':>8} {'cores':>6} {'IMU in/out':>11}")
    for r in rows:
        base = baseline.get(r["preset"])
        r["ratio_vs_fp32"] = r["frames_per_s"] / base if base else float("nan")
        size = f"{r['size'][1]}x{r['size'][0]}"
        prec = f"{r['precision']}->{r['precision_used']}:{r['backend_used']}"
        print(f"{r['preset']:<7} {size:<8} {prec:<24} {r['frames_per_s']:9.2f} {r['latency_p50_ms']:8.1f} "
              f"{r['latency_p95_ms']:8.1f} {r['ratio_vs_fp32']:8.2f} {r['nets_mean_ms']:8.1f} "
              f"{r['node_processing_mean_ms']:8.1f} {r['node_cores_used']:6.2f} "
              f"{r['imu_received_by_node']:>5}/{r['imu_published']:<5}")
    out = {"benchmark": "node_end_to_end_dds", "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                                                           "processor": platform.processor()},
           "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, "rows": rows}
    write_json_atomic(args.out, out)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
