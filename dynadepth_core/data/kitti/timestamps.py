"""KITTI raw timestamp files: ``YYYY-MM-DD HH:MM:SS.fffffffff`` strings -> integer ns (UTC).

The strings are parsed field by field (no float seconds, no local time zone): the date and time go
through :func:`calendar.timegm` (always UTC) and the fraction is read as up to 9 digits, so a stamp
equals its string to the nanosecond whatever ``TZ`` the machine has.
"""

from __future__ import annotations

import calendar
import re
from pathlib import Path

from dynadepth_core.data.kitti.errors import KittiError

_STAMP = re.compile(r"^\s*(\d{4})-(\d{2})-(\d{2})[ T](\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?\s*$")


def parse_stamp_ns(text: str) -> int:
    """``'2011-09-26 13:02:25.964389445'`` -> ns since the Unix epoch, UTC."""
    match = _STAMP.match(text)
    if match is None:
        raise KittiError(f"bad KITTI timestamp {text!r}: expected 'YYYY-MM-DD HH:MM:SS.fffffffff'")
    year, month, day, hour, minute, second = (int(g) for g in match.groups()[:6])
    frac = (match.group(7) or "").ljust(9, "0")
    try:
        seconds = calendar.timegm((year, month, day, hour, minute, second, 0, 0, 0))
    except (ValueError, OverflowError) as err:
        raise KittiError(f"bad KITTI timestamp {text!r}: {err}") from err
    return seconds * 1_000_000_000 + int(frac)


def read_timestamps(path: Path) -> list[int | None]:
    """All stamps of a ``timestamps.txt``; unparsable lines become None (callers count/skip them)."""
    if not path.is_file():
        raise KittiError(f"missing timestamps file {path}: is this a KITTI raw drive directory?")
    stamps: list[int | None] = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            stamps.append(parse_stamp_ns(line))
        except KittiError:
            stamps.append(None)
    return stamps
