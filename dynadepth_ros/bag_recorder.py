"""``bag_recorder``: record chosen DDS topics into an mcap (or sqlite3) rosbag2 - a wheel-install convenience.

With a full ROS 2 install use ``ros2 bag record``. Each topic is subscribed *raw* (the CDR bytes are
written untouched) once it appears in the ROS graph, with a QoS compatible with its publishers.
The bag is written atomically: into a hidden temp directory beside ``--out``, renamed onto it when
recording stops (SIGINT, SIGTERM, ``--duration``, ``--max-messages`` or ``--idle-stop``), so a half-written bag never
appears under the final name. Receive times are stamped on the node clock (``--use-sim-time`` for
``/clock``), as ``ros2 bag record`` does.

Example::

    bag_recorder --out out/rec /depth_node/depth /depth_node/odometry /diagnostics
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from dynadepth_core.errors import DynaDepthError
from dynadepth_ros.bag_player import message_class
from dynadepth_ros.errors import BagToolError

DRAIN_MAX = 2000
"""At most this many queued messages of one topic are written per callback."""
_STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
# Pinned typestores (DESIGN.md section 7), the same choice as dynadepth_core.data.bag_writer; rosbags
# alone is imported here so the recorder starts without torch.
_STORES = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY, "kilted": Stores.ROS2_KILTED}
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


def _offered_qos(latched: bool) -> Qos:
    """The QoS written into metadata.yaml (what `ros2 bag play` will offer)."""
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1 if latched else 10,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )


class RawBagWriter:
    """Atomic rosbag2 writer of raw CDR messages (bag version 8, pinned typestore)."""

    def __init__(self, out_dir: Path, storage: str = "mcap", distro: str = "humble", overwrite: bool = False) -> None:
        if storage not in _STORAGES:
            raise BagToolError(f"unknown storage {storage!r}: use mcap or sqlite3")
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not overwrite:
            raise BagToolError(f"{self.out_dir} exists already: choose another --out or pass --overwrite")
        self.overwrite = overwrite
        if distro not in _STORES:
            raise BagToolError(f"unknown --distro {distro!r}: use one of {', '.join(_STORES)}")
        self.typestore: Typestore = get_typestore(_STORES[distro])
        self.out_dir.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.out_dir.name}.partial-", dir=self.out_dir.parent))
        self._writer = Writer(self._tmp / self.out_dir.name, version=8, storage_plugin=_STORAGES[storage])
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str, latched: bool = False) -> None:
        """Register ``topic``; raises BagToolError when ``msgtype`` is unknown to the typestore."""
        if topic in self._connections:
            return
        try:
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=self.typestore, offered_qos_profiles=[_offered_qos(latched)]
            )
        except Exception as err:
            raise BagToolError(f"cannot record {topic}: type {msgtype} unknown to the bag typestore ({err})") from err
        self.counts[topic] = 0

    def write(self, topic: str, stamp_ns: int, raw: bytes) -> None:
        """Append one raw CDR message received at ``stamp_ns``."""
        self._writer.write(self._connections[topic], max(int(stamp_ns), 0), raw)
        self.counts[topic] += 1

    def close(self) -> Path:
        """Finish the bag and move it onto ``out_dir`` (replacing it only with ``overwrite``)."""
        try:
            self._writer.close()
            built = self._tmp / self.out_dir.name
            if self.out_dir.exists():
                if not self.overwrite:
                    raise BagToolError(f"{self.out_dir} appeared while recording: not overwriting it")
                os.replace(self.out_dir, self._tmp / ".replaced")
            os.replace(built, self.out_dir)
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)
        return self.out_dir


def _qos_for(node: Node, topic: str, depth: int) -> tuple[QoSProfile, bool]:
    """A subscription QoS that matches every publisher of ``topic``; and whether it is latched."""
    infos = node.get_publishers_info_by_topic(topic)
    best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
    latched = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    ), latched


class BagRecorder:
    """Subscribes ``topics`` raw as they appear in the graph and writes them into ``writer``."""

    def __init__(self, node: Node, writer: RawBagWriter, topics: Sequence[str], depth: int = 1000) -> None:
        self.node = node
        self.writer = writer
        self.wanted = [node.resolve_topic_name(t) for t in topics]
        self.depth = depth
        self._subs: dict[str, Any] = {}
        self.total = 0
        self.last_message = time.monotonic()  # when the newest message arrived (monotonic clock)

    @property
    def complete(self) -> bool:
        """True once every wanted topic is subscribed."""
        return all(t in self._subs for t in self.wanted)

    def discover(self) -> None:
        """Subscribe the wanted topics that have appeared since the last call."""
        graph = dict(self.node.get_topic_names_and_types())
        for topic in self.wanted:
            if topic in self._subs or topic not in graph:
                continue
            msgtype = graph[topic][0]
            cls = message_class(msgtype)
            if cls is None:
                self.node.get_logger().warning(f"cannot record {topic}: {msgtype} is not importable here")
                self._subs[topic] = None
                continue
            qos, latched = _qos_for(self.node, topic, self.depth)
            self.writer.add_topic(topic, msgtype, latched)
            self._subs[topic] = self.node.create_subscription(
                cls, topic, lambda raw, t=topic: self._on_message(t, raw), qos, raw=True
            )
            print(f"bag_recorder: subscribed {topic} ({msgtype})", flush=True)

    def _on_message(self, topic: str, raw: bytes) -> None:
        self._write(topic, raw)
        # Take what else is queued on this topic right away: one executor turn per message would
        # cost milliseconds each and fall behind a 1 kHz IMU.
        sub = self._subs.get(topic)
        if sub is None:  # the first message can arrive before create_subscription returned
            return
        for _ in range(DRAIN_MAX):
            try:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, True)
            except AttributeError:  # another rclpy: one message per executor turn
                return
            if taken is None:
                return
            self._write(topic, taken[0])

    def _write(self, topic: str, raw: bytes) -> None:
        self.writer.write(topic, self.node.get_clock().now().nanoseconds, bytes(raw))
        self.total += 1
        self.last_message = time.monotonic()


_STOP = {"requested": False}


def _request_stop(signum: int, frame: object) -> None:
    _STOP["requested"] = True


def build_parser() -> argparse.ArgumentParser:
    """The command-line options of ``bag_recorder``."""
    parser = argparse.ArgumentParser(
        prog="bag_recorder",
        description="Record DDS topics into an mcap/sqlite3 rosbag2 (raw CDR; atomic; a convenience - "
        "with a full ROS install use `ros2 bag record`). Stop with Ctrl-C.",
    )
    parser.add_argument("topics", nargs="+", help="topics to record (subscribed once they appear)")
    parser.add_argument("--out", "-o", type=Path, required=True, help="bag directory to create")
    parser.add_argument("--storage", choices=sorted(_STORAGES), default="mcap", help="storage plugin (default mcap)")
    parser.add_argument("--distro", default="humble", help="message definitions embedded (humble, jazzy, kilted)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out bag")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until SIGINT)")
    parser.add_argument("--idle-stop", type=float, default=0.0,
                        help="stop once no message arrived for this many seconds, after the first (0 = off); "
                        "for scripts: record until the stream ends")
    parser.add_argument("--max-messages", type=int, default=0, help="stop after this many messages (0 = no limit)")
    parser.add_argument("--use-sim-time", action="store_true", help="stamp receive times with /clock")
    parser.add_argument("--queue-depth", type=int, default=1000, help="subscription history depth")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 once the bag is written, 2 on bad options, 1 when a stop left no bag."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(rclpy.utilities.remove_ros_args(["bag_recorder", *argv])[1:])
    rclpy.init(args=["bag_recorder", *argv], signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)
    node = Node("bag_recorder", parameter_overrides=[])
    if args.use_sim_time:
        node.set_parameters([rclpy.parameter.Parameter("use_sim_time", value=True)])
    writer: RawBagWriter | None = None
    try:
        writer = RawBagWriter(args.out, args.storage, args.distro, args.overwrite)
        recorder = BagRecorder(node, writer, args.topics, args.queue_depth)
        t0 = time.monotonic()
        announced = False
        next_discovery = 0.0
        while not _STOP["requested"]:
            now = time.monotonic()
            if now >= next_discovery and not recorder.complete:
                recorder.discover()
                next_discovery = now + 0.2
            if recorder.complete and not announced:
                print(f"bag_recorder: recording {len(recorder.wanted)} topics into {args.out}", flush=True)
                announced = True
            if args.duration and now - t0 >= args.duration:
                break
            if args.max_messages and recorder.total >= args.max_messages:
                break
            if args.idle_stop and recorder.total and now - recorder.last_message >= args.idle_stop:
                break
            rclpy.spin_once(node, timeout_sec=0.05)
        out = writer.close()
        writer = None
        counts = ", ".join(f"{t}: {n}" for t, n in recorder.writer.counts.items())
        print(f"bag_recorder: wrote {recorder.total} messages to {out} ({counts})", flush=True)
        return 0
    except (DynaDepthError, OSError) as err:
        print(f"bag_recorder: error: {err}", file=sys.stderr)
        return 2
    finally:
        if writer is not None:  # an error before close: keep what was recorded
            try:
                writer.close()
            except Exception as err:
                print(f"bag_recorder: could not finish the bag: {err}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
