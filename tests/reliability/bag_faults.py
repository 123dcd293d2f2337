"""Damaged and mislabelled bags for the reliability tests (built from the toy drive in tmp dirs)."""

from __future__ import annotations

import shutil
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg

from dynadepth_core.data.bag_reader import BagReader
from dynadepth_core.data.bag_writer import typestore_for
from dynadepth_core.data.toy_bag import ToyBagSpec, write_toy_bag


def data_file(bag: Path) -> Path:
    """The .mcap / .db3 file of a rosbag2 directory."""
    return next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))


def copy_bag(src: Path, dst: Path) -> Path:
    """Copy a bag directory; returns ``dst``."""
    shutil.copytree(src, dst)
    return dst


def truncated(src: Path, dst: Path, keep: float = 0.5) -> Path:
    """A copy whose storage file keeps only its first ``keep`` fraction (a recorder killed mid-write)."""
    copy_bag(src, dst)
    f = data_file(dst)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * keep)])
    return dst


def overwritten(src: Path, dst: Path) -> Path:
    """A copy with 4 kB of 0xff in the middle of its storage file (bit rot, a bad copy)."""
    copy_bag(src, dst)
    f = data_file(dst)
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 4096] = b"\xff" * 4096
    f.write_bytes(bytes(data))
    return dst


def without_metadata(src: Path, dst: Path) -> Path:
    """A copy without metadata.yaml."""
    copy_bag(src, dst)
    (dst / "metadata.yaml").unlink()
    return dst


def garbled_metadata(src: Path, dst: Path) -> Path:
    """A copy whose metadata.yaml is not YAML."""
    copy_bag(src, dst)
    (dst / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n  {version: 8,\n")
    return dst


def renamed_topics(src: Path, dst: Path, prefix: str = "/sensors") -> Path:
    """The same messages under other topic names (``/camera/image_raw`` -> ``/sensors/camera/image_raw``)."""
    store = typestore_for("humble")
    with BagReader(src) as reader, Writer(dst, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for conn in reader.reader.connections:
            conns[conn.id] = writer.add_connection(prefix + conn.topic, conn.msgtype, typestore=store)
        for conn, bag_ns, raw in reader.reader.messages():
            writer.write(conns[conn.id], bag_ns, bytes(raw))
    return dst


BLOB_MSG = "uint8[] data\nstring note\n"


def unknown_types(src: Path, dst: Path) -> Path:
    """The toy drive with its image topic re-typed as an unknown ``acme_msgs/msg/Blob`` (and a String IMU)."""
    store = typestore_for("humble")
    store.register(get_types_from_msg(BLOB_MSG, "acme_msgs/msg/Blob"))
    blob = store.types["acme_msgs/msg/Blob"]
    string = store.types["std_msgs/msg/String"]
    import numpy as np

    with BagReader(src) as reader, Writer(dst, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for conn in reader.reader.connections:
            if conn.topic == "/camera/image_raw":
                conns[conn.id] = writer.add_connection(conn.topic, "acme_msgs/msg/Blob", typestore=store)
            elif conn.topic == "/imu/data":
                conns[conn.id] = writer.add_connection(conn.topic, "std_msgs/msg/String", typestore=store)
            else:
                conns[conn.id] = writer.add_connection(conn.topic, conn.msgtype, typestore=store)
        for conn, bag_ns, raw in reader.reader.messages():
            if conn.topic == "/camera/image_raw":
                raw = store.serialize_cdr(blob(data=np.zeros(16, np.uint8), note="x"), "acme_msgs/msg/Blob")
            elif conn.topic == "/imu/data":
                raw = store.serialize_cdr(string(data="imu?"), "std_msgs/msg/String")
            writer.write(conns[conn.id], bag_ns, bytes(raw))
    return dst


def build_cases(root: Path) -> dict[str, Path]:
    """Every damaged / mislabelled bag, by name, plus the good ones (``good_mcap``, ``good_sqlite3``)."""
    cases: dict[str, Path] = {}
    for storage in ("mcap", "sqlite3"):
        good = write_toy_bag(root / f"good_{storage}", ToyBagSpec(frames=6, width=64, height=32, storage=storage))
        cases[f"good_{storage}"] = good
        cases[f"truncated_{storage}"] = truncated(good, root / f"truncated_{storage}")
        cases[f"overwritten_{storage}"] = overwritten(good, root / f"overwritten_{storage}")
        cases[f"no_metadata_{storage}"] = without_metadata(good, root / f"no_metadata_{storage}")
        cases[f"garbled_metadata_{storage}"] = garbled_metadata(good, root / f"garbled_metadata_{storage}")
        cases[f"empty_file_{storage}"] = copy_bag(good, root / f"empty_file_{storage}")
        data_file(cases[f"empty_file_{storage}"]).write_bytes(b"")
    cases["renamed_topics"] = renamed_topics(cases["good_mcap"], root / "renamed_topics")
    cases["unknown_types"] = unknown_types(cases["good_mcap"], root / "unknown_types")
    return cases
