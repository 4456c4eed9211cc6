"""The command line: argparse subcommands, each a thin call into the library.

``main(argv) -> int``: 0 on success, 1 on a typed error (one line on stderr), 2 on a usage
error. Each subcommand is registered by an ``_add_<name>(subparsers)`` function below that sets
``func``; heavy modules are imported inside the command, so ``videomocap --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from videomocap import __version__
from videomocap.errors import FormatError, SourceError


class UsageError(Exception):
    """A command was called with arguments that make no sense together (exit 2)."""


Command = Callable[[argparse.Namespace], int]
_REGISTRY: list[Callable[[argparse._SubParsersAction], None]] = []


def subcommand(add: Callable[[argparse._SubParsersAction], None]):
    """Register ``add(subparsers)``, which adds one subcommand and sets its ``func``."""
    _REGISTRY.append(add)
    return add


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="videomocap",
        description="Motion capture from video or depth to CMU-convention ASF/AMC and BVH.",
    )
    parser.add_argument("--version", action="version", version=f"videomocap {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in _REGISTRY:
        add(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse exits 2 on usage errors, 0 on --help
        return int(exit_.code or 0)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as error:
        print(f"videomocap {args.command}: {error}", file=sys.stderr)
        return 2
    except (FormatError, SourceError, FileNotFoundError, IsADirectoryError) as error:
        print(f"videomocap {args.command}: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"videomocap {args.command}: interrupted", file=sys.stderr)
        return 130


# Subcommands are registered below, one function each (keep them thin).
