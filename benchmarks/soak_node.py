"""Soak ``depth_node`` over real DDS: camera and IMU at full rate for minutes, with some bad input.

    .venv/bin/python -m benchmarks.soak_node [--duration 300] [--camera-hz 30] [--imu-hz 1000]
                                            [--width 64 --height 32] [--bad-every 50] [--json out/bench/soak.json]

The node runs in a subprocess (own ROS_DOMAIN_ID, localhost discovery, untrained ``cpu`` model at
64x64); this process publishes ``sensor_msgs/Image`` + ``CameraInfo`` at ``--camera-hz`` and
``sensor_msgs/Imu`` at ``--imu-hz`` (reliable, paced by the wall clock, stamps = the ideal
schedule), and every ``--bad-every``-th image / CameraInfo / 1000-th IMU sample is broken (wrong
step, zero focal length, NaN). It samples the node's RSS from ``/proc`` every second and reads
its ``/diagnostics``. Reported: IMU sent / received by the node / lost, bad input counted vs sent,
depth frames received, frames dropped as stale (by design: the newest frame wins), RSS at the end
of the warm-up (first quarter) and at the end, and the growth between them.

``tests/reliability/test_soak.py`` runs the same for 20 s in CI.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]


@dataclass
class SoakResult:
    """What one soak run measured."""

    duration_s: float
    camera_hz: float
    imu_hz: float
    images_sent: int = 0
    bad_images_sent: int = 0
    bad_camera_info_sent: int = 0
    imu_sent: int = 0
    bad_imu_sent: int = 0
    imu_received: int = -1
    imu_lost: int = -1
    imu_publish_blocked: int = 0
    imu_behind_s: float = 0.0
    depth_received: int = 0
    diagnostics: dict[str, str] = field(default_factory=dict)
    rss_mb: list[float] = field(default_factory=list)
    rss_warm_mb: float = float("nan")
    rss_end_mb: float = float("nan")
    rss_growth_mb: float = float("nan")
    node_alive: bool = False
    drain_s: float = float("nan")
    node_log_tail: str = ""


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _node_params(width: int, height: int) -> dict[str, Any]:
    return {
        "checkpoint": "random",
        "estimator.random_preset": "cpu",
        "estimator.seed": 3,
        "input_width": 64,
        "input_height": 64,
        "precision": "fp32",
        "publish.colored": False,
        "diagnostics_period_s": 0.5,
        "qos.imu.reliability": "reliable",
        "qos.imu.depth": 20000,
    }


def run_soak(duration_s: float = 20.0, camera_hz: float = 30.0, imu_hz: float = 1000.0, width: int = 64,
             height: int = 32, bad_every: int = 50, env: dict[str, str] | None = None,
             workdir: Path | None = None, start_timeout_s: float = 120.0,
             drain_timeout_s: float = 60.0) -> SoakResult:
    """Run the node for ``duration_s`` under load (see the module docstring); the node is stopped after."""
    import os

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image, Imu
    from std_msgs.msg import Header

    from dynadepth_ros import conversions as conv
    from dynadepth_ros.pipeline import node_command, write_params_file
    from tests.proc_util import OutputCollector

    if env is not None:  # this process's DDS participant must share the node's domain and discovery range
        os.environ.update({k: v for k, v in env.items() if k.startswith(("ROS_", "RMW_"))})
    workdir = Path(workdir or tempfile.mkdtemp(prefix="soak-"))
    params = write_params_file(workdir / "params.yaml", _node_params(width, height))
    res = SoakResult(duration_s=duration_s, camera_hz=camera_hz, imu_hz=imu_hz)
    proc = subprocess.Popen(node_command(params), env=env, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    node_out = OutputCollector(proc)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("soak_driver", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spin: threading.Thread | None = None
    try:
        if not node_out.wait_for("depth_node started", timeout=start_timeout_s):
            raise RuntimeError(f"depth_node did not start:\n{node_out.text()[-3000:]}")
        reliable = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE)
        pub_img = node.create_publisher(Image, "/camera/image_raw", 10)
        pub_info = node.create_publisher(CameraInfo, "/camera/camera_info", 10)
        pub_imu = node.create_publisher(Imu, "/imu/data", reliable)
        depth_count = [0]
        last_diag: dict[str, str] = {}
        node.create_subscription(Image, "/depth_node/depth", lambda m: depth_count.__setitem__(0, depth_count[0] + 1),
                                 10)

        def on_diag(msg: DiagnosticArray) -> None:
            for status in msg.status:
                if status.name.startswith("depth_node"):
                    last_diag.clear()
                    last_diag.update({kv.key: kv.value for kv in status.values})

        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        spin = threading.Thread(target=executor.spin, daemon=True)
        spin.start()
        # wait until the node subscribed to the IMU (reliable matching), so no sample goes to nobody
        deadline = time.monotonic() + 30
        while pub_imu.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        K = np.array([[0.6 * width, 0, (width - 1) / 2], [0, 0.6 * width, (height - 1) / 2], [0, 0, 1.0]])
        rng = np.random.default_rng(0)
        frames = [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(8)]
        t0_ns = time.time_ns()
        start = time.monotonic()
        n_img = n_imu = 0
        next_rss = start
        while True:
            now = time.monotonic() - start
            if now >= duration_s:
                break
            while n_imu <= now * imu_hz:  # every IMU sample due by now
                stamp = t0_ns + round(n_imu * 1e9 / imu_hz)
                msg = Imu(header=Header(stamp=conv.ns_to_stamp(stamp), frame_id="imu"))
                msg.linear_acceleration.y = -9.81
                msg.angular_velocity.y = 0.05
                if bad_every and n_imu % 1000 == 999:
                    msg.angular_velocity.x = float("nan")
                    res.bad_imu_sent += 1
                try:
                    pub_imu.publish(msg)
                except RCLError:  # reliable writer full for 100 ms: the node is behind; retry this sample
                    res.imu_publish_blocked += 1
                    if bad_every and n_imu % 1000 == 999:
                        res.bad_imu_sent -= 1
                    break
                n_imu += 1
            while n_img <= now * camera_hz:
                stamp = t0_ns + round(n_img * 1e9 / camera_hz)
                header = Header(stamp=conv.ns_to_stamp(stamp), frame_id="camera")
                info = conv.K_to_camera_info(K, width, height, header)
                if bad_every and n_img % bad_every == bad_every // 2:
                    info.k[0] = 0.0  # zero focal length: refused, the previous calibration stays
                    res.bad_camera_info_sent += 1
                pub_info.publish(info)
                img = conv.rgb_to_image(frames[n_img % len(frames)], header, "bgr8")
                if bad_every and n_img % bad_every == bad_every - 1:
                    img.step = 5  # inconsistent step
                    res.bad_images_sent += 1
                pub_img.publish(img)
                n_img += 1
            if time.monotonic() >= next_rss:
                res.rss_mb.append(_rss_mb(proc.pid))
                next_rss += 1.0
            time.sleep(0.0005)
        res.images_sent, res.imu_sent = n_img, n_imu
        res.imu_behind_s = duration_s - n_imu / imu_hz
        # let the queues drain: wait while the node's IMU count still grows (a slow IMU callback
        # works off a backlog), at most drain_timeout_s
        good = res.imu_sent - res.bad_imu_sent
        deadline = time.monotonic() + drain_timeout_s
        seen, last_progress = -1, time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.5)
            count = int(last_diag.get("imu_received", -1))
            if count > seen:
                seen, last_progress = count, time.monotonic()
            if count >= good or time.monotonic() - last_progress > 3.0:
                time.sleep(1.0)
                break
        res.drain_s = time.monotonic() - start - duration_s
        res.rss_mb.append(_rss_mb(proc.pid))
        res.diagnostics = dict(last_diag)
        res.depth_received = depth_count[0]
        res.imu_received = int(last_diag.get("imu_received", -1))
        res.imu_lost = res.imu_sent - res.bad_imu_sent - res.imu_received
        res.node_alive = proc.poll() is None
        warm = max(1, len(res.rss_mb) // 4)
        res.rss_warm_mb = float(res.rss_mb[warm])
        res.rss_end_mb = float(res.rss_mb[-1])
        res.rss_growth_mb = res.rss_end_mb - res.rss_warm_mb
    finally:
        executor.shutdown()
        if spin is not None:
            # Join before destroying the node and the context: a spin thread left running across
            # rclpy.shutdown was seen busy-looping with the GIL and starving this thread for minutes.
            spin.join(timeout=10)
        node.destroy_node()
        rclpy.shutdown(context=context)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        node_out.finish(timeout=30)
        res.node_log_tail = node_out.text()[-4000:]
    return res


def _table(res: SoakResult) -> str:
    d = res.diagnostics
    rows = [
        ("duration [s]", f"{res.duration_s:.0f}"),
        ("camera / IMU rate [Hz]", f"{res.camera_hz:.0f} / {res.imu_hz:.0f}"),
        ("images sent (bad)", f"{res.images_sent} ({res.bad_images_sent})"),
        ("IMU sent (bad NaN)", f"{res.imu_sent} ({res.bad_imu_sent})"),
        ("IMU received by the node", str(res.imu_received)),
        ("IMU publishes blocked (node behind, retried)", str(res.imu_publish_blocked)),
        ("IMU schedule behind at the end [s]", f"{res.imu_behind_s:.2f}"),
        ("node IMU callback rate at the end [Hz]", d.get("imu_rate_hz", "?")),
        ("IMU lost", str(res.imu_lost)),
        ("bad_image / bad_camera_info / bad_imu counted", f"{d.get('bad_image', '0')} / "
         f"{d.get('bad_camera_info', '0')} / {d.get('bad_imu', '0')}"),
        ("depth frames received", str(res.depth_received)),
        ("frames dropped stale (newest wins)", d.get("frames_dropped_stale", "?")),
        ("estimator IMU overflow", d.get("estimator_imu_overflow", "?")),
        ("RSS after warm-up / end [MB]", f"{res.rss_warm_mb:.1f} / {res.rss_end_mb:.1f}"),
        ("RSS growth [MB] (ratio)", f"{res.rss_growth_mb:+.1f} ({res.rss_end_mb / res.rss_warm_mb:.3f})"),
        ("IMU backlog drain after the end [s]", f"{res.drain_s:.1f}"),
        ("filter resets (spurious on a monotonic stream)", d.get("filter_resets", "?")),
        ("node alive at the end", str(res.node_alive)),
    ]
    width = max(len(r[0]) for r in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def main(argv: list[str] | None = None) -> int:
    """CLI of the long soak."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=300.0, help="seconds at full rate (default 300)")
    parser.add_argument("--camera-hz", type=float, default=30.0)
    parser.add_argument("--imu-hz", type=float, default=1000.0)
    parser.add_argument("--width", type=int, default=64)
    parser.add_argument("--height", type=int, default=32)
    parser.add_argument("--bad-every", type=int, default=50, help="every N-th image/CameraInfo is broken (0: none)")
    parser.add_argument("--json", type=Path, default=REPO / "out" / "bench" / "soak_node.json")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from tests.conftest import make_ros_env

    res = run_soak(args.duration, args.camera_hz, args.imu_hz, args.width, args.height, args.bad_every,
                   env=make_ros_env())
    print(_table(res))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_name(args.json.name + ".tmp")
    tmp.write_text(json.dumps({k: v for k, v in asdict(res).items() if k != "node_log_tail"}, indent=2))
    tmp.replace(args.json)
    print(f"wrote {args.json}")
    return 0 if res.node_alive and res.imu_lost == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
