"""``rssi-centre``: the control centre's command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib.metadata import version


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rssi-centre",
        description="Control centre: locates road vehicles from Wi-Fi probe RSSI heard by APs.",
    )
    parser.add_argument(
        "--version", action="version", version=f"%(prog)s {version('rssi-road-positioning')}"
    )
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
