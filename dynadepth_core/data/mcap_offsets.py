"""Direct random access to messages of *uncompressed* mcap files via their message indexes.

``rosbags`` reads a bag-time range by parsing whole chunks (about 1 MiB each), which is half of a
``BagDataset`` sample's cost. An mcap file's summary lists every chunk and, per chunk and
channel, a MessageIndex of ``(log_time, offset)`` pairs; for an uncompressed chunk the message
record then sits at a fixed position in the file, so one ``pread`` fetches it. Compressed chunks,
files without a summary, or anything unexpected make :func:`message_offsets` return None and the
caller falls back to range reads. Record layout: mcap specification, "Chunk", "Message Index",
"Message" (https://mcap.dev/spec).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

_OP_MESSAGE, _OP_MESSAGE_INDEX = 0x05, 0x07
# opcode (1) + record length (8) + start/end time (16) + uncompressed size (8) + crc (4)
_CHUNK_FIXED = 1 + 8 + 16 + 8 + 4


def mcap_files(bag: Path) -> list[Path] | None:
    """The mcap file(s) of a bag (a rosbag2 directory or a bare .mcap), None if not mcap."""
    if bag.suffix == ".mcap":
        return [bag]
    if not bag.is_dir():
        return None
    import yaml

    info = (yaml.safe_load((bag / "metadata.yaml").read_text()) or {}).get("rosbag2_bagfile_information", {})
    if info.get("storage_identifier") != "mcap" or info.get("compression_mode"):
        return None
    return [bag / p for p in info.get("relative_file_paths", [])]


def message_offsets(bag: Path, topics: set[str]) -> dict[str, dict[int, tuple[int, int]]] | None:
    """``{topic: {log_time_ns: (file_index, record_offset)}}`` for ``topics``, or None (see module).

    A log time that occurs twice on a topic maps to ``(-1, -1)`` (ambiguous: use a range read).
    """
    from mcap.reader import make_reader

    files = mcap_files(bag)
    if not files:
        return None
    out: dict[str, dict[int, tuple[int, int]]] = {t: {} for t in topics}
    for fi, path in enumerate(files):
        with path.open("rb") as fh:
            try:
                summary = make_reader(fh).get_summary()
            except Exception:  # no summary (truncated file) or a format the package rejects
                return None
            if summary is None or not summary.chunk_indexes:
                return None
            wanted = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in topics}
            for chunk in summary.chunk_indexes:
                if chunk.compression:
                    return None
                base = chunk.chunk_start_offset + _CHUNK_FIXED + 4 + len(chunk.compression.encode()) + 8
                for cid, idx_offset in chunk.message_index_offsets.items():
                    if cid not in wanted:
                        continue
                    fh.seek(idx_offset)
                    head = fh.read(1 + 8 + 2 + 4)
                    op, _, chan, nbytes = struct.unpack("<BQHI", head)
                    if op != _OP_MESSAGE_INDEX or chan != cid:
                        return None
                    pairs = struct.unpack(f"<{nbytes // 8}Q", fh.read(nbytes))
                    table = out[wanted[cid]]
                    for log_time, rel in zip(pairs[0::2], pairs[1::2]):
                        table[log_time] = (-1, -1) if log_time in table else (fi, base + rel)
    return out


def read_message(fd: int, offset: int, expect_log_time: int) -> bytes | None:
    """The serialized payload of the Message record at ``offset`` of file descriptor ``fd``.

    Returns None if the record there is not a message with ``expect_log_time`` (caller falls back).
    """
    try:
        head = os.pread(fd, 1 + 8 + 2 + 4 + 8 + 8, offset)
        if len(head) < 31:
            return None
        op, length, _, _, log_time, _ = struct.unpack("<BQHIQQ", head)
        if op != _OP_MESSAGE or log_time != expect_log_time or not 22 <= length < 1 << 34:
            return None
        size = length - (2 + 4 + 8 + 8)
        data = os.pread(fd, size, offset + 31)
    except (OSError, OverflowError):
        return None
    return data if len(data) == size else None
