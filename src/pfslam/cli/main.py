"""The ``pfslam`` command.  Thin: parses arguments, calls the library, writes outputs.

Each subcommand is a module of this package with ``register(subparsers)``; it sets
``func(args) -> int`` as the parser default.  Modules are imported here, but each imports the heavy
library parts lazily inside its ``func``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = ["simulate", "map", "localize", "slam", "demo", "datasets", "eval"]


class InputError(Exception):
    """Bad user input; printed as ``pfslam: error: ...`` with exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pfslam", description="Probabilistic robot localization and SLAM.")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"pfslam.cli.{name.replace('-', '_')}")
        except ModuleNotFoundError as exc:  # a command module not written yet
            if exc.name == f"pfslam.cli.{name}":
                continue
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from pfslam import __version__

        print(__version__)
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"pfslam: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pfslam: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
