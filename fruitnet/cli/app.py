"""The parser of the ``fruitnet`` command and its single error path."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence

from fruitnet import __version__
from fruitnet.device import configure_cpu
from fruitnet.errors import FruitnetError

#: Subcommand → module in :mod:`fruitnet.cli` (each has ``add_arguments(parser)``, ``run(args)``
#: and a docstring whose first line is the mode's summary).
COMMANDS = {
    "train": "train",
    "val": "val",
    "predict": "predict",
    "export": "export",
    "benchmark": "benchmark",
    "ablate": "ablate",
    "import": "import_weights",
    "check": "check",
    "synth": "synth",
    "analyze": "analyze",
    "info": "info",
    "active": "active",
}

#: Errors a user can fix; anything else is a bug and keeps its traceback.
EXPECTED_ERRORS = (FruitnetError, ValueError, OSError)


def _module(mode: str):
    return importlib.import_module(f"fruitnet.cli.{COMMANDS[mode]}")


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser: ``fruitnet MODE ...`` (``fruitnet MODE --help`` for a mode)."""
    lines = [f"  {mode:<10} {(_module(mode).__doc__ or '').splitlines()[0]}" for mode in COMMANDS]
    parser = argparse.ArgumentParser(
        prog="fruitnet",
        description="Perception toolkit for fruit-harvesting robots.",
        epilog="modes:\n" + "\n".join(lines) + "\n\nRun 'fruitnet MODE --help' for the options "
        "of a mode. Errors print one line ('error: ...') and exit 2; FRUITNET_DEBUG=1 shows the "
        "traceback.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"fruitnet {__version__}")
    parser.add_argument("mode", choices=list(COMMANDS), metavar="MODE", help="what to run")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="the mode's arguments")
    return parser


def command_parser(mode: str) -> argparse.ArgumentParser:
    """The parser of one mode (``fruitnet train``, ...), from its module."""
    module = _module(mode)
    parser = argparse.ArgumentParser(
        prog=f"fruitnet {mode}",
        description=module.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    module.add_arguments(parser)
    parser.set_defaults(run=module.run)
    return parser


def _one_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``fruitnet ARGV`` (default ``sys.argv[1:]``) and return the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        build_parser().parse_args(argv)  # help, --version, or a usage error: exits
        return 2
    parser = command_parser(argv[0])
    # intermixed parsing (options after positionals) cannot take sub-actions (`fruitnet active`)
    parse = parser.parse_args if parser._subparsers is not None else parser.parse_intermixed_args
    args = parse(argv[1:])
    configure_cpu()
    try:
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except EXPECTED_ERRORS as err:
        if os.environ.get("FRUITNET_DEBUG"):
            raise
        print(f"error: {_one_line(err)}", file=sys.stderr)
        return int(getattr(err, "exit_code", 2))


def tool(mode: str) -> Callable[[Sequence[str] | None], int]:
    """``main`` of a ``tools/<name>.py`` shim: ``tool("train")(argv)`` = ``fruitnet train ARGV``."""

    def run(argv: Sequence[str] | None = None) -> int:
        return main([mode, *(sys.argv[1:] if argv is None else argv)])

    run.__doc__ = f"``fruitnet {mode} ARGV``."
    return run
