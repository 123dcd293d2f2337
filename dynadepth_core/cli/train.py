"""`dynadepth train` (not implemented yet: filled in by its issue)."""

from __future__ import annotations

import argparse

from dynadepth_core.errors import DynaDepthError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of `dynadepth train`."""
    parser.add_argument("rest", nargs="*", help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Run `dynadepth train`."""
    raise DynaDepthError("'dynadepth train' is not implemented in this version yet")
