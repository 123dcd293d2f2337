"""Progress bars that keep logs clean: live on a terminal, rate-limited lines elsewhere.

tqdm redraws with ``\\r`` several times a second; written into a file, a CI log or ``make demo``
output that becomes hundreds of lines. :func:`progress_bar` returns a tqdm bar that behaves as usual
on an interactive terminal and, when stderr is not one, prints at most one line every
:data:`NON_TTY_INTERVAL_S` seconds (and the final state), or nothing with ``enabled=False``.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any

from tqdm import tqdm

NON_TTY_INTERVAL_S = 30.0
"""Seconds between two progress lines when stderr is not a terminal."""


def is_terminal() -> bool:
    """Whether stderr (where tqdm writes) is an interactive terminal."""
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):  # replaced or closed stream
        return False


def progress_bar(
    iterable: Iterable[Any] | None = None, *, total: float | None = None, desc: str = "", unit: str = "it",
    enabled: bool = True, **kwargs: Any,
) -> tqdm:
    """A tqdm bar: live on a terminal, one line per :data:`NON_TTY_INTERVAL_S` otherwise (see module doc)."""
    if not is_terminal():
        kwargs.setdefault("mininterval", NON_TTY_INTERVAL_S)
        kwargs.setdefault("maxinterval", NON_TTY_INTERVAL_S * 2)
        kwargs.setdefault("ncols", 100)
        kwargs["dynamic_ncols"] = False
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=not enabled, **kwargs)
