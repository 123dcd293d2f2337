"""``bag_player``: play a rosbag2 bag (mcap or sqlite3) over DDS - a convenience for wheel installs.

With a full ROS 2 install use ``ros2 bag play`` instead; this tool exists because ``rosbag2_py``
and the ``ros2`` CLI are not available as PyPI wheels. It publishes the recorded CDR bytes as they
are (rclpy's ``Publisher.publish`` accepts serialised ``bytes``), paced by the bag time scaled by
``--rate``, with ``/clock`` (``rosgraph_msgs/Clock``) for ``use_sim_time`` consumers. Topics whose
type has no Python message package here (e.g. ``tf2_msgs`` in the wheel set) are skipped with one
line each. ``/tf_static`` (any topic offered transient-local in the bag) is published latched.

Example::

    bag_player out/demo/drive --rate 1.0 --loop 2 --wait-topics /camera/image_raw
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosbags.highlevel import AnyReader, AnyReaderError
from rosgraph_msgs.msg import Clock

from dynadepth_core.errors import DynaDepthError
from dynadepth_ros.conversions import ns_to_stamp
from dynadepth_ros.errors import BagToolError


def message_class(msgtype: str) -> Any | None:
    """The rclpy message class of ``pkg/msg/Name`` (None when that package is not installed)."""
    parts = msgtype.split("/")
    if len(parts) != 3:
        return None
    try:
        module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    except ImportError:
        return None
    return getattr(module, parts[2], None)


def _is_latched(conn: Any) -> bool:
    """True when the bag offered the topic transient-local (``/tf_static`` and friends)."""
    if conn.topic.endswith("tf_static"):
        return True
    profiles = getattr(getattr(conn, "ext", None), "offered_qos_profiles", "") or ""
    text = profiles if isinstance(profiles, str) else str(profiles)
    return "transient_local" in text.lower() or "durability: 1" in text


@dataclass
class PlayStats:
    """What one play run did."""

    published: int = 0
    skipped_topics: int = 0
    loops: int = 0
    wall_s: float = 0.0


class BagPlayer:
    """Publishes a bag's raw messages on ``node`` (see the module docstring)."""

    def __init__(
        self,
        node: Node,
        bag: Path,
        topics: Sequence[str] | None = None,
        rate: float = 1.0,
        clock_hz: float = 100.0,
        publish_clock: bool = True,
        remap: dict[str, str] | None = None,
        queue_depth: int = 1000,
    ) -> None:
        if rate <= 0:
            raise BagToolError(f"--rate must be > 0, got {rate}")
        self.node = node
        self.bag = Path(bag)
        try:
            # rosbags alone (no torch import): the player starts in about a second
            self.reader = AnyReader([self.bag])
            self.reader.open()
        except (AnyReaderError, OSError, ValueError) as err:
            raise BagToolError(f"cannot open bag {bag}: {err}") from err
        if not self.reader.is2:
            raise BagToolError(f"{bag} is a ROS 1 bag: convert it to rosbag2 first (rosbags-convert)")
        have = {c.topic for c in self.reader.connections}
        chosen = list(topics) if topics else sorted(have)
        missing = [t for t in chosen if t not in have]
        if missing:
            raise BagToolError(f"topic(s) {', '.join(missing)} not in bag {bag}; available: {', '.join(sorted(have))}")
        self.rate = rate
        self.clock_period_ns = int(1e9 / clock_hz) if clock_hz > 0 else 0
        self.clock_pub: Publisher | None = node.create_publisher(Clock, "/clock", 10) if publish_clock else None
        self.publishers: dict[str, Publisher] = {}
        self.stats = PlayStats()
        self._last_clock = -(1 << 62)
        remap = remap or {}
        log = node.get_logger()
        for conn in self.reader.connections:
            if conn.topic not in chosen or conn.topic in self.publishers:
                continue
            cls = message_class(conn.msgtype)
            if cls is None:
                log.info(f"skipping {conn.topic}: message type {conn.msgtype} is not importable here")
                self.stats.skipped_topics += 1
                continue
            latched = _is_latched(conn)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=1 if latched else queue_depth,
                reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
            self.publishers[conn.topic] = node.create_publisher(cls, remap.get(conn.topic, conn.topic), qos)
        self.topics = [t for t in chosen if t in self.publishers]

    def wait_for_subscribers(self, topics: Sequence[str], timeout_s: float) -> bool:
        """Wait until each of ``topics`` has at least one matched subscriber (DDS discovery)."""
        deadline = time.monotonic() + timeout_s
        wanted = [self.publishers[t] for t in topics if t in self.publishers]
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in wanted):
                return True
            time.sleep(0.05)
        return False

    def _publish_clock(self, bag_ns: int) -> None:
        if self.clock_pub is not None:
            self.clock_pub.publish(Clock(clock=ns_to_stamp(bag_ns)))

    def play_once(self) -> int:
        """Play the bag once in real time / ``rate``; returns the number of messages published.

        Messages are streamed from the bag (memory stays bounded whatever the bag's size).
        """
        start_ns = int(self.reader.start_time)
        wall0 = time.monotonic()
        self._last_clock = -(1 << 62)
        count = 0
        conns = [c for c in self.reader.connections if c.topic in self.topics]
        try:
            for conn, bag_ns, raw in self.reader.messages(conns):
                self._wait_until(wall0 + (int(bag_ns) - start_ns) * 1e-9 / self.rate, wall0, start_ns)
                if self.clock_period_ns and bag_ns - self._last_clock >= self.clock_period_ns:
                    self._last_clock = int(bag_ns)
                    self._publish_clock(int(bag_ns))
                self.publishers[conn.topic].publish(bytes(raw))
                count += 1
        except (AnyReaderError, OSError, ValueError) as err:
            raise BagToolError(f"bag {self.bag} is damaged after {count} messages: {err}") from err
        self.stats.published += count
        self.stats.loops += 1
        return count

    def _wait_until(self, target: float, wall0: float, start_ns: int) -> None:
        """Sleep until the wall time ``target``, keeping /clock ticking through gaps between messages."""
        while (now := time.monotonic()) < target:
            clock_ns = start_ns + int((now - wall0) * self.rate * 1e9)
            if self.clock_period_ns and clock_ns - self._last_clock >= self.clock_period_ns:
                self._last_clock = clock_ns
                self._publish_clock(clock_ns)
            time.sleep(min(target - now, 0.005))

    def close(self) -> None:
        """Close the bag."""
        self.reader.close()


def _parse_remap(items: Sequence[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        if ":=" not in item:
            raise BagToolError(f"--remap needs FROM:=TO, got {item!r}")
        src, dst = item.split(":=", 1)
        out[src] = dst
    return out


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def build_parser() -> argparse.ArgumentParser:
    """The command-line options of ``bag_player``."""
    parser = argparse.ArgumentParser(
        prog="bag_player",
        description="Play a rosbag2 bag (mcap/sqlite3) over DDS, publishing the recorded CDR bytes "
        "(a convenience; with a full ROS install use `ros2 bag play`).",
    )
    parser.add_argument("bag", type=Path, help="rosbag2 directory (or .mcap/.db3 file)")
    parser.add_argument("--topics", nargs="+", default=None, help="topics to play (default: all)")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    parser.add_argument("--loop", type=int, default=1, help="play this many times (0 = forever); time jumps back")
    parser.add_argument("--clock-hz", type=float, default=100.0, help="/clock rate in Hz (0 = only with messages)")
    parser.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    parser.add_argument("--remap", nargs="*", default=[], metavar="FROM:=TO", help="publish a topic under another name")
    parser.add_argument("--wait-topics", nargs="*", default=[], help="wait until these topics have a subscriber")
    parser.add_argument("--wait-timeout", type=float, default=30.0, help="seconds to wait for subscribers")
    parser.add_argument("--delay", type=float, default=0.0, help="seconds to sleep after discovery, before playing")
    parser.add_argument("--queue-depth", type=int, default=1000, help="publisher history depth")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 when the bag was played, 2 on a bad bag/option, 130 on SIGINT."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = rclpy.utilities.remove_ros_args(["bag_player", *argv])[1:]
    args = build_parser().parse_args(ros_args)
    rclpy.init(args=["bag_player", *argv], signal_handler_options=SignalHandlerOptions.NO)
    # Explicit handlers: a shell starts background jobs with SIGINT ignored, and Python keeps that.
    signal.signal(signal.SIGINT, _raise_interrupt)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    node = Node("bag_player")
    player: BagPlayer | None = None
    try:
        player = BagPlayer(
            node, args.bag, args.topics, args.rate, args.clock_hz, not args.no_clock, _parse_remap(args.remap),
            args.queue_depth,
        )
        print(f"bag_player: {args.bag}: {len(player.topics)} topics "
              f"({player.stats.skipped_topics} skipped), rate {args.rate}", flush=True)
        if args.wait_topics and not player.wait_for_subscribers(args.wait_topics, args.wait_timeout):
            print(f"bag_player: warning: no subscriber on {args.wait_topics} after {args.wait_timeout} s; "
                  "playing anyway", flush=True)
        time.sleep(max(args.delay, 0.0))
        wall0 = time.monotonic()
        loop = 0
        while args.loop == 0 or loop < args.loop:
            n = player.play_once()
            loop += 1
            print(f"bag_player: loop {loop}: published {n} messages", flush=True)
        player.stats.wall_s = time.monotonic() - wall0
        print(f"bag_player: done: {player.stats.published} messages in {player.stats.wall_s:.1f} s", flush=True)
        time.sleep(0.5)  # let reliable writers hand the tail to the subscribers
        return 0
    except KeyboardInterrupt:
        print("bag_player: interrupted", file=sys.stderr)
        return 130
    except (DynaDepthError, OSError) as err:
        print(f"bag_player: error: {err}", file=sys.stderr)
        return 2
    finally:
        if player is not None:
            player.close()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
