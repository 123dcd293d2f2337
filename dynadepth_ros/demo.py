"""``make demo`` (placeholder until the node issue lands): prints what exists and exits 0."""

from __future__ import annotations

import sys

from dynadepth_core.cli.main import SUBCOMMANDS


def main() -> int:
    """Print the available pieces of the product."""
    print("dynadepth demo: the end-to-end demo lands with the node issue; available subcommands:")
    for name, text in SUBCOMMANDS.items():
        print(f"  dynadepth {name:<10} {text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
