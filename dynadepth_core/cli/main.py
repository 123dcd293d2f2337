"""The ``dynadepth`` command: one CLI with subcommands.

Each subcommand lives in its own module ``dynadepth_core.cli.<name>`` that defines
``add_arguments(parser: argparse.ArgumentParser) -> None`` and ``run(args: argparse.Namespace) -> int``.
Modules are imported only when their subcommand runs, so ``dynadepth --help`` is instant.

Errors raised on purpose (:class:`~dynadepth_core.errors.DynaDepthError`, and ``OSError`` from
files) are printed as one line naming the problem, exit status 2; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from dynadepth_core.errors import DynaDepthError

# name -> one-line help. The order is the order of `dynadepth --help`.
SUBCOMMANDS: dict[str, str] = {
    "synth": "render a synthetic camera+IMU drive into a rosbag2 bag (and optionally KITTI raw layout)",
    "inspect": "summarise a bag: topics, rates, IMU coverage and what training would accept",
    "kitti2bag": "convert a KITTI raw drive (synced images + 100 Hz extract OXTS) into a rosbag2 bag",
    "euroc2bag": "convert a EuRoC/ASL folder (mav0: cameras, 200 Hz IMU, ground truth) into a rosbag2 bag",
    "train": "train the DynaDepth depth/pose networks from bags (CPU, GPU, torchrun for many)",
    "calibrate": "fit a trained model's depth level and pose covariance from IMU + GNSS bags (no ground truth)",
    "eval": "evaluate depth, scale and ego-motion (with covariance) on a bag with ground truth",
    "replay": "run the node's estimator offline on a bag and write its output topics into a bag",
    "ablate": "train and evaluate the paper's Table 3/4 variants on synthetic data",
}


def _top_parser() -> argparse.ArgumentParser:
    lines = [f"  {name:<10} {text}" for name, text in SUBCOMMANDS.items()]
    parser = argparse.ArgumentParser(
        prog="dynadepth",
        description="DynaDepth: metric monocular depth with IMU-learned scale, and fused ego-motion.",
        epilog="subcommands:\n" + "\n".join(lines) + "\n\nRun `dynadepth <subcommand> --help` for its options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("subcommand", nargs="?", choices=list(SUBCOMMANDS), metavar="SUBCOMMAND")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dynadepth`` console script. Returns the exit status."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args_list
    args_list = [a for a in args_list if a != "--debug"]
    if debug:  # also shows the expected warnings of graph building (estimator.fast_backends.quiet_graph_build)
        os.environ["DYNADEPTH_DEBUG"] = "1"
    if not args_list or args_list[0] not in SUBCOMMANDS:
        parser = _top_parser()
        if not args_list:
            parser.print_help()
            return 0
        parser.parse_args(args_list[:1])  # prints help for -h, or an error for unknown names
        return 0
    name = args_list[0]
    module = importlib.import_module(f"dynadepth_core.cli.{name.replace('-', '_')}")
    sub = argparse.ArgumentParser(prog=f"dynadepth {name}", description=SUBCOMMANDS[name])
    sub.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    module.add_arguments(sub)
    args = sub.parse_args(args_list[1:])
    args.debug = debug
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        print(f"dynadepth {name}: interrupted", file=sys.stderr)
        return 130
    except (DynaDepthError, OSError) as err:
        if debug:
            raise
        print(f"dynadepth {name}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
