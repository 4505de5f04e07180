"""The ``pfslam`` command.  Thin: parses arguments, calls the library, writes outputs.

Each subcommand is a module of this package with ``register(subparsers)``; it sets
``func(args) -> int`` as the parser default.  Modules are imported here, but each imports the heavy
library parts lazily inside its ``func``.
"""

from __future__ import annotations

import importlib
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import argparse

COMMANDS = ["simulate", "map", "localize", "slam", "demo", "datasets", "eval"]


class InputError(Exception):
    """Bad user input; printed as ``pfslam: error: ...`` with exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    import argparse  # here, inside main's handling of Ctrl-C (it is most of the start-up's imports)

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
    """Run ``pfslam`` with ``argv`` (default ``sys.argv[1:]``); returns the exit code.

    Ctrl-C anywhere, start-up (importing the command modules, parsing) included, prints
    ``pfslam: interrupted`` and returns 130; a command that stops cleanly on it returns 130 itself.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.showwarning = _show_warning  # restored on leaving the block
        return _main(argv)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as ``pfslam: warning: ...`` lines on stderr (no Python source line)."""
    print(f"pfslam: warning: {message}", file=sys.stderr if file is None else file)


def _main(argv: list[str] | None) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.version:
            from pfslam import __version__

            print(__version__)
            return 0
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"pfslam: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pfslam: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
