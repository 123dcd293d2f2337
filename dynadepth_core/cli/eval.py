"""`dynadepth eval` (not implemented yet: filled in by its issue)."""

from __future__ import annotations

import argparse

from dynadepth_core.errors import DynaDepthError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the options of `dynadepth eval`."""
    parser.add_argument("rest", nargs="*", help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    """Run `dynadepth eval`."""
    raise DynaDepthError("'dynadepth eval' is not implemented in this version yet")
