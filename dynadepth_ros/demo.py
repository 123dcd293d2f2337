"""``make demo`` (``python -m dynadepth_ros.demo``): the whole product on a synthetic drive, over real DDS.

1. Render a small synthetic camera+IMU drive with ``dynadepth synth`` into ``out/demo/drive`` (kept
   and reused on later runs).
2. Start ``depth_node`` (the shipped model; extrinsics from the bag's ``/tf_static``; ``use_sim_time``),
   ``bag_recorder`` on the node's outputs, and ``bag_player`` on the drive, as separate processes
   talking DDS in their own ``ROS_DOMAIN_ID`` with localhost-only discovery.
3. Stop them, score the recorded depth and odometry against the drive's ground truth
   (:mod:`dynadepth_ros.output_eval`), and write ``out/demo/report.json``, ``report.md`` and pictures.

A few minutes at most on 2 cores (most of it the rendering of the first run). Exit 0 on success.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dynadepth_core.data.schema import DEFAULT_TOPICS
from dynadepth_core.estimator.config import WHEELED_VEHICLE
from dynadepth_ros.output_eval import GroundTruth, NodeOutputs, read_ground_truth, read_outputs, score
from dynadepth_ros.pipeline import (
    NODE_OUTPUT_TOPICS,
    isolated_ros_env,
    node_command,
    player_command,
    recorder_command,
    rig_parameters,
    write_params_file,
)
from dynadepth_ros.proc_output import OutputCollector

REPO = Path(__file__).resolve().parents[1]


class Proc:
    """A child process whose merged output is collected into a log (and echoed with a prefix when verbose)."""

    def __init__(self, name: str, cmd: list[str], env: dict[str, str], log: Path, verbose: bool) -> None:
        self.name = name
        self.log = log
        self.proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self._out = OutputCollector(self.proc, log=log, echo_prefix=f"  [{name}] " if verbose else None)

    @property
    def lines(self) -> list[str]:
        """Output lines so far."""
        return self._out.lines

    def text(self) -> str:
        """Output so far."""
        return self._out.text()

    def wait_for(self, needle: str, timeout: float) -> bool:
        """True once ``needle`` was printed; False on timeout or exit."""
        return self._out.wait_for(needle, timeout)

    def stop(self, timeout: float = 30.0) -> int:
        """SIGINT, wait (SIGKILL after ``timeout``), return the exit status."""
        return self._out.stop(timeout)


def _bag_complete(bag: Path) -> bool:
    return (bag / "metadata.yaml").is_file()


def make_drive(out: Path, frames: int, width: int, height: int, seed: int) -> None:
    """Render the demo drive with ``dynadepth synth`` unless a complete one exists."""
    if _bag_complete(out):
        print(f"demo: using the existing drive {out} (delete it to render a new one)")
        return
    print(f"demo: rendering a {frames}-frame {width}x{height} synthetic drive into {out} ...", flush=True)
    cmd = [sys.executable, "-m", "dynadepth_core.cli.main", "synth", "--out", str(out), "--frames", str(frames),
           "--width", str(width), "--height", str(height), "--seed", str(seed), "--overwrite"]
    subprocess.run(cmd, cwd=REPO, check=True)


def _strip_samples(bag: Path, outputs: NodeOutputs, gt: GroundTruth, count: int = 4) -> list[Any]:
    """A few frames (image, predicted depth, GT depth) for the report's picture."""
    from types import SimpleNamespace

    from dynadepth_core.data.bag_reader import BagReader
    from dynadepth_core.data.convert import image_msg_to_rgb

    stamps = [s for s in gt.image_stamps if s in outputs.depth and s in gt.depth]
    if not stamps:
        return []
    chosen = {stamps[int(i)] for i in np.linspace(0, len(stamps) - 1, min(count, len(stamps)))}
    images: dict[int, np.ndarray] = {}
    with BagReader(bag) as reader:
        for _t, _b, msgtype, raw in reader.raw_messages([DEFAULT_TOPICS.image]):
            msg = reader.deserialize(raw, msgtype)
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            if stamp in chosen:
                images[stamp] = image_msg_to_rgb(msg)
    return [SimpleNamespace(index=gt.image_stamps.index(s), image=images.get(s, np.zeros((2, 2, 3), np.uint8)),
                            pred=outputs.depth[s], gt=gt.depth[s]) for s in sorted(chosen)]


def _pictures(out_dir: Path, bag: Path, outputs: NodeOutputs, gt: GroundTruth) -> list[str]:
    from dynadepth_core.evaluation.plots import depth_strip, trajectory_topview
    from dynadepth_core.files import write_bytes_atomic

    written: list[str] = []
    samples = _strip_samples(bag, outputs, gt)
    if samples:
        write_bytes_atomic(out_dir / "depth_strip.png", depth_strip(samples, 80.0))
        written.append("depth_strip.png")
    stamps = [s for s in gt.image_stamps if s in outputs.odom]
    if len(stamps) >= 2 and gt.odom_stamps.size:
        from dynadepth_core.data.ground_truth import interpolate_odometry

        q = np.array(stamps, dtype=np.int64)
        zeros = np.zeros((gt.odom_stamps.size, 3))
        T_gt, _, _ = interpolate_odometry(gt.odom_stamps, gt.T_odom_base, zeros, zeros, q)
        T_est = np.stack([outputs.odom[s][0] for s in stamps])
        ok = np.isfinite(T_gt).all(axis=(1, 2))
        if ok.sum() >= 2:
            # start the estimate at the first ground-truth pose (odom is the node's own origin)
            T_est = T_gt[ok][0] @ np.linalg.inv(T_est[ok][0]) @ T_est[ok]
            png = trajectory_topview({"gt": T_gt[ok][:, :3, 3], "fused": T_est[:, :3, 3]})
            write_bytes_atomic(out_dir / "trajectory.png", png)
            written.append("trajectory.png")
    return written


def _fmt(value: Any, spec: str = ".3f") -> str:
    try:
        return format(float(value), spec)
    except (TypeError, ValueError):
        return "n/a"


def write_report(out_dir: Path, report: dict[str, Any]) -> None:
    """report.json and a short report.md (atomic writes)."""
    from dynadepth_core.files import json_safe, write_json_atomic, write_text_atomic

    write_json_atomic(out_dir / "report.json", json_safe(report))
    s = report["summary"]
    lines = [
        "# dynadepth_ros demo report", "",
        f"Drive: `{report['drive']}` ({s['frames_played']} frames); model: `{report['model']}`.", "",
        "| quantity | value |", "|---|---|",
        f"| frames with depth / played | {s['frames_published']} / {s['frames_played']} |",
        f"| depth AbsRel (metric, no scaling) | {_fmt(s.get('abs_rel_metric'))} |",
        f"| depth AbsRel (median-scaled) | {_fmt(s.get('abs_rel_median_scaled'))} |",
        f"| scale ratio median(gt)/median(pred) | {_fmt(s.get('scale_ratio_mean'))} |",
        f"| RPE translation [m/frame] | {_fmt(s.get('rpe_trans_m'))} |",
        f"| RPE rotation [deg/frame] | {_fmt(s.get('rpe_rot_deg'))} |",
        f"| node depth rate [Hz] | {_fmt(s.get('depth_rate_hz'), '.2f')} |",
        f"| latency stamp->publish p50 / p95 [ms] | {s.get('latency_p50_ms')} / {s.get('latency_p95_ms')} |",
        f"| processing per frame (mean) [ms] | {s.get('processing_mean_ms')} |", "",
    ]
    if "random" in str(report["model"]):
        lines += ["**The model is UNTRAINED (random weights): the shipped checkpoint was not installed, so the "
                  "numbers above only show that the pipeline runs.**", ""]
    lines += [
        "How it was made: `python -m dynadepth_ros.demo` started `depth_node` (use_sim_time, extrinsics from the "
        "drive's /tf_static), `bag_recorder` on its outputs and `bag_player` on the drive at rate "
        f"{report['rate']}, as separate processes over DDS (own ROS_DOMAIN_ID, localhost only). Depth is scored "
        "per image against /ground_truth/depth (valid pixels 1e-3..80 m, no crop) and averaged over images; "
        "RPE compares consecutive base_link poses of ~/odometry with /ground_truth/odom. Rate and latency "
        "come from the node's last /diagnostics (latency: image stamp to publish on the node clock = bag "
        "time; processing: receipt to publish, wall clock). Frames the node could not keep up with were "
        "dropped as stale (it always works on the newest frame).", "",
    ]
    lines += [f"![{name}]({name})" for name in report.get("pictures", [])]
    write_text_atomic(out_dir / "report.md", "\n".join(lines) + "\n")


def run_demo(args: argparse.Namespace) -> int:
    """The demo (see the module docstring); returns the exit status."""
    out_dir: Path = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    drive = out_dir / "drive"
    make_drive(drive, args.frames, args.width, args.height, args.seed)
    # the demo drive is a car: the wheeled-vehicle profile (config/estimator/wheeled_vehicle.yaml)
    vehicle = {f"estimator.{k}": v for k, v in WHEELED_VEHICLE.items()}
    params: dict[str, Any] = {"use_sim_time": True, **rig_parameters(drive), **vehicle}
    if args.checkpoint:
        params["checkpoint"] = args.checkpoint
    params_file = write_params_file(out_dir / "depth_node_params.yaml", params)
    domain = int(os.environ.get("ROS_DOMAIN_ID", "") or 100 + os.getpid() % 2)
    env = isolated_ros_env(domain)
    outputs_bag = out_dir / "outputs"
    if outputs_bag.exists():
        shutil.rmtree(outputs_bag)
    print(f"demo: starting depth_node, bag_recorder and bag_player (ROS_DOMAIN_ID={domain}, localhost only)")
    node = Proc("depth_node", node_command(params_file), env, out_dir / "depth_node.log", args.verbose)
    procs = [node]
    try:
        if not node.wait_for("depth_node started", timeout=300):
            print(f"demo: error: depth_node did not start; its output:\n{node.text()[-3000:]}", file=sys.stderr)
            return 1
        model = node.text().split("model=", 1)[1].split(" ", 1)[0] if "model=" in node.text() else "?"
        # --idle-stop: the recorder ends once the node has published its last frame (use_sim_time: the
        # node's diagnostics stop with /clock)
        rec = Proc("bag_recorder", recorder_command(outputs_bag, extra=["--idle-stop", "4"]), env,
                   out_dir / "bag_recorder.log", args.verbose)
        procs.append(rec)
        if not rec.wait_for(f"recording {len(NODE_OUTPUT_TOPICS)} topics", timeout=120):
            print(f"demo: error: the recorder did not see the node's topics:\n{rec.text()[-2000:]}", file=sys.stderr)
            return 1
        inputs = [DEFAULT_TOPICS.image, DEFAULT_TOPICS.camera_info, DEFAULT_TOPICS.imu]
        print(f"demo: playing {drive} at rate {args.rate} through DDS ...", flush=True)
        play_cmd = player_command(drive, rate=args.rate, wait_topics=inputs, extra=["--wait-timeout", "120"])
        player = subprocess.run(play_cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
        (out_dir / "bag_player.log").write_text(player.stdout + player.stderr)
        if player.returncode != 0:
            print(f"demo: error: bag_player failed:\n{player.stdout}{player.stderr}", file=sys.stderr)
            return 1
        try:
            rec.proc.wait(timeout=120)  # ends by itself (--idle-stop); stop() below is the fallback
        except subprocess.TimeoutExpired:
            pass
        if rec.stop() != 0 or not (outputs_bag / "metadata.yaml").is_file():
            print(f"demo: error: the recorder did not write {outputs_bag}:\n{rec.text()[-2000:]}", file=sys.stderr)
            return 1
    finally:
        for proc in reversed(procs):
            proc.stop()
    print("demo: scoring the recorded outputs against the ground truth ...", flush=True)
    outputs, gt = read_outputs(outputs_bag), read_ground_truth(drive)
    scores = score(outputs, gt)
    diag = outputs.diagnostics
    odo = scores.get("odometry", {})
    summary = {
        "frames_played": len(gt.image_stamps),
        "frames_published": len(set(outputs.depth_stamps)),
        "abs_rel_metric": scores.get("abs_rel_metric"),
        "abs_rel_median_scaled": scores.get("abs_rel_median_scaled"),
        "scale_ratio_mean": scores.get("scale_ratio_mean"),
        "rpe_trans_m": odo.get("rpe_trans_m"),
        "rpe_rot_deg": odo.get("rpe_rot_deg"),
        "depth_rate_hz": diag.get("depth_rate_hz"),
        "latency_p50_ms": diag.get("latency_p50_ms"),
        "latency_p95_ms": diag.get("latency_p95_ms"),
        "processing_mean_ms": diag.get("processing_mean_ms"),
        "vision_only": diag.get("vision_only"),
        "frames_dropped_stale": diag.get("frames_dropped_stale"),
    }
    report = {"drive": str(drive), "model": model, "rate": args.rate, "summary": summary, "scores": scores,
              "diagnostics": diag}
    report["pictures"] = _pictures(out_dir, drive, outputs, gt)
    write_report(out_dir, report)
    untrained = "random" in model
    print("")
    print("dynadepth demo summary" + (" (UNTRAINED random model: the shipped model is missing)" if untrained else ""))
    print(f"  frames with depth      {summary['frames_published']} / {summary['frames_played']}"
          f"   ({summary['frames_dropped_stale']} dropped as stale: the node always runs the newest frame)")
    print(f"  depth AbsRel (metric)  {_fmt(summary['abs_rel_metric'])}   median-scaled "
          f"{_fmt(summary['abs_rel_median_scaled'])}")
    print(f"  scale ratio            {_fmt(summary['scale_ratio_mean'])}   (1.0 = metric)")
    print(f"  RPE                    {_fmt(summary['rpe_trans_m'])} m/frame, {_fmt(summary['rpe_rot_deg'])} deg/frame")
    print(f"  node                   {_fmt(summary['depth_rate_hz'], '.1f')} Hz, latency p50 "
          f"{summary['latency_p50_ms']} ms / p95 {summary['latency_p95_ms']} ms, "
          f"processing {summary['processing_mean_ms']} ms")
    print(f"  report                 {out_dir / 'report.md'} (+ report.json, pictures, logs in {out_dir}/)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Options of the demo (all optional)."""
    parser = argparse.ArgumentParser(prog="python -m dynadepth_ros.demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "out" / "demo", help="output folder (default out/demo)")
    parser.add_argument("--frames", type=int, default=100, help="frames of the rendered drive (default 100)")
    parser.add_argument("--width", type=int, default=320, help="image width (default 320)")
    parser.add_argument("--height", type=int, default=96, help="image height (default 96)")
    parser.add_argument("--seed", type=int, default=3, help="synthetic world seed (default 3)")
    parser.add_argument("--rate", type=float, default=1.0, help="bag playback rate (default 1.0 = real time)")
    parser.add_argument("--checkpoint", default="", help="model checkpoint (default: the shipped model)")
    parser.add_argument("--verbose", action="store_true", help="echo the processes' output")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``make demo``."""
    args = build_parser().parse_args(argv)
    try:
        return run_demo(args)
    except KeyboardInterrupt:
        print("demo: interrupted", file=sys.stderr)
        return 130
    except subprocess.CalledProcessError as err:
        print(f"demo: error: {' '.join(map(str, err.cmd[:4]))} ... failed with status {err.returncode}",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

