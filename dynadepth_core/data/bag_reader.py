"""Read ROS 1 and ROS 2 bags (mcap, sqlite3) with ``rosbags.highlevel.AnyReader``.

``BagReader(paths)`` accepts a rosbag2 directory (with ``metadata.yaml``), a bare ``.mcap`` /
``.db3`` file, or one or more ROS 1 ``.bag`` files. The typestore is built from the message
definitions embedded in the bag (rosbag2 since Humble and mcap embed them); for bags without
definitions (ROS 1 index-less or old rosbag2 sqlite3) ``default_typestore`` is used.

Stamps: :meth:`BagReader.messages` reports the **header stamp** (sensor clock) of each message
(the bag receive time for messages without a header, e.g. ``tf2_msgs/TFMessage``) and yields them in
header-stamp order, using a bounded reorder window over the bag-time order of the recording.
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from dynadepth_core.data.bag_writer import typestore_for
from dynadepth_core.data.errors import BagError

PathLike = str | os.PathLike[str]


def header_stamp_ns(msg: Any, fallback_ns: int) -> int:
    """Header stamp of ``msg`` in ns, or ``fallback_ns`` if it has no header."""
    header = getattr(msg, "header", None)
    if header is None:
        return int(fallback_ns)
    stamp = header.stamp
    # ROS 2 builtin_interfaces/Time has `nanosec`, ROS 1 Time has `nsec`.
    nsec = getattr(stamp, "nanosec", None)
    if nsec is None:
        nsec = stamp.nsec
    return int(stamp.sec) * 1_000_000_000 + int(nsec)


def _resolve_typestore(default: str | Typestore | None) -> Typestore | None:
    if default is None or not isinstance(default, str):
        return default
    if default in ("noetic", "ros1", "ros1_noetic"):
        return get_typestore(Stores.ROS1_NOETIC)
    return typestore_for(default)


def check_bag_paths(paths: PathLike | Sequence[PathLike]) -> list[Path]:
    """Normalise and validate bag paths; raise :class:`BagError` with a fix for each problem."""
    items = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    if not items:
        raise BagError("no bag given: pass a rosbag2 directory, a .mcap/.db3 file or ROS 1 .bag files")
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if not p.exists():
            raise BagError(f"bag {p} does not exist: check the path")
        if p.is_dir():
            if not (p / "metadata.yaml").is_file():
                raise BagError(
                    f"{p} is a directory without metadata.yaml, so not a rosbag2 bag: pass the bag "
                    "directory that holds metadata.yaml, or its .mcap/.db3 file directly"
                )
        elif p.suffix not in (".bag", ".mcap", ".db3"):
            raise BagError(f"{p}: unrecognised bag file type {p.suffix!r} (expected a directory, .mcap, .db3 or .bag)")
        out.append(p)
    ros1 = [p.suffix == ".bag" for p in out]
    if any(ros1) and not all(ros1):
        raise BagError("cannot mix ROS 1 .bag files and ROS 2 bags in one BagReader: read them separately")
    if not any(ros1) and len(out) > 1:
        raise BagError(f"{len(out)} ROS 2 bags given: open each with its own BagReader (one rosbag2 bag each)")
    return out


def _one_line(err: BaseException) -> str:
    """A third-party error as one line (YAML parser errors span several), with its type if bare."""
    text = " ".join(str(err).split())
    return text or type(err).__name__


class BagReader:
    """Read one bag (or several ROS 1 bag files as one recording).

    Args:
        paths: rosbag2 directory, ``.mcap``/``.db3`` file, or ROS 1 ``.bag`` file(s).
        default_typestore: typestore for bags without embedded definitions: a distro name
            (``"humble"``, ``"jazzy"``, ``"kilted"``, ``"noetic"``) or a rosbags ``Typestore``.
            Default: Noetic for ROS 1 bags, Humble otherwise.

    Use as a context manager or call :meth:`open` / :meth:`close`.
    """

    def __init__(self, paths: PathLike | Sequence[PathLike], default_typestore: str | Typestore | None = None) -> None:
        self.paths = check_bag_paths(paths)
        self.is_ros1 = self.paths[0].suffix == ".bag"
        if default_typestore is None:
            default_typestore = "noetic" if self.is_ros1 else "humble"
        self._default_typestore = _resolve_typestore(default_typestore)
        self._reader: AnyReader | None = None

    @property
    def name(self) -> str:
        """Display name of the bag (its first path)."""
        return str(self.paths[0])

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> BagReader:
        """Open the bag (reads the metadata and message definitions)."""
        if self._reader is not None:
            return self
        try:
            reader = AnyReader(self.paths, default_typestore=self._default_typestore)
            reader.open()
        except (AnyReaderError, FileNotFoundError, OSError) as err:
            raise BagError(f"cannot open bag {self.name}: {_one_line(err)}") from err
        except Exception as err:  # rosbags raises a few bare errors on damaged files
            raise BagError(f"cannot open bag {self.name} (damaged or truncated?): {_one_line(err)}") from err
        self._reader = reader
        return self

    def close(self) -> None:
        """Close the bag (idempotent)."""
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()

    def __enter__(self) -> BagReader:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        # An open reader holds file handles: a pickled copy (DataLoader worker) re-opens lazily.
        state = dict(self.__dict__)
        state["_reader"] = None
        return state

    @property
    def reader(self) -> AnyReader:
        """The open ``AnyReader`` (opens on first use)."""
        self.open()
        assert self._reader is not None
        return self._reader

    # ------------------------------------------------------------------ queries
    @property
    def typestore(self) -> Typestore:
        """The typestore built from the bag's message definitions."""
        return self.reader.typestore

    def topics(self) -> dict[str, tuple[str, int]]:
        """``{topic: (msgtype, message count)}`` of every topic in the bag."""
        return {name: (info.msgtype or "?", int(info.msgcount)) for name, info in self.reader.topics.items()}

    def start_end_ns(self) -> tuple[int, int]:
        """Bag-time span ``(first, last)`` in ns from the bag's index / metadata."""
        return int(self.reader.start_time), int(self.reader.end_time)

    def check_topics(self, topics: Iterable[str]) -> None:
        """Raise :class:`BagError` naming the available topics if any of ``topics`` is missing."""
        have = self.reader.topics
        missing = [t for t in topics if t not in have]
        if missing:
            raise BagError(
                f"topic(s) {', '.join(missing)} not in bag {self.name}; available: {', '.join(sorted(have)) or 'none'}"
                " (set the topic names, e.g. BagTopics(image=...), to match the bag)"
            )

    def connections(self, topics: Iterable[str]) -> list[Any]:
        """The rosbags connections of ``topics`` (checked to exist)."""
        topics = list(topics)
        self.check_topics(topics)
        wanted = set(topics)
        return [c for c in self.reader.connections if c.topic in wanted]

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        """Decode one raw message of ``msgtype``."""
        try:
            return self.reader.deserialize(bytes(raw), msgtype)
        except BagError:
            raise
        except Exception as err:  # corrupt CDR raises struct/index/unicode errors, not only AnyReaderError
            raise BagError(f"cannot decode a {msgtype} message in {self.name}: {_one_line(err)}") from err

    def raw_messages(
        self, topics: Iterable[str], start_ns: int | None = None, stop_ns: int | None = None
    ) -> Iterator[tuple[str, int, str, bytes | memoryview]]:
        """``(topic, bag_time_ns, msgtype, raw)`` in bag-time order, bag time in [start, stop)."""
        conns = self.connections(topics)
        try:
            for conn, bag_ns, raw in self.reader.messages(conns, start=start_ns, stop=stop_ns):
                yield conn.topic, int(bag_ns), conn.msgtype, raw
        except BagError:
            raise
        except Exception as err:
            raise BagError(
                f"bag {self.name} is damaged or truncated: reading stopped with: {_one_line(err)}"
            ) from err

    def messages(
        self,
        topics: Iterable[str],
        start_ns: int | None = None,
        stop_ns: int | None = None,
        reorder_window_ns: int = 500_000_000,
    ) -> Iterator[tuple[str, int, Any]]:
        """Decoded ``(topic, header_stamp_ns, msg)`` in header-stamp order.

        ``start_ns``/``stop_ns`` filter on *bag* time. A message is held back until the bag time has
        passed its header stamp by ``reorder_window_ns``, so header stamps that lag the receive time
        by less than the window come out sorted; memory is bounded by the window.
        """
        heap: list[tuple[int, int, str, Any]] = []
        seq = 0
        for topic, bag_ns, msgtype, raw in self.raw_messages(topics, start_ns, stop_ns):
            msg = self.deserialize(raw, msgtype)
            if not hasattr(msg, "header") and not hasattr(msg, "transforms"):
                # callers read header.stamp / frame_id: a header-less type here means a mislabelled topic
                raise BagError(
                    f"topic {topic} in bag {self.name} has type {msgtype}, which has no header: dynadepth reads "
                    "sensor_msgs / nav_msgs / tf2_msgs messages there; set the topic names to match the bag"
                )
            heapq.heappush(heap, (header_stamp_ns(msg, bag_ns), seq, topic, msg))
            seq += 1
            while heap and heap[0][0] <= bag_ns - reorder_window_ns:
                stamp, _, t, m = heapq.heappop(heap)
                yield t, stamp, m
        while heap:
            stamp, _, t, m = heapq.heappop(heap)
            yield t, stamp, m
