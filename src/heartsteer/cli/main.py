"""The ``heartsteer`` command: the only place that parses arguments or exits.

Each subcommand lives in its own module of this package and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a
callable taking the parsed namespace. Exit status: 0 on success, 2 on bad
input or config (one line on stderr, no traceback), 1 on an internal error.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback

from heartsteer import __version__
from heartsteer.errors import HeartsteerError

#: Subcommand modules, in the order ``heartsteer --help`` lists them.
SUBCOMMANDS = ("simulate", "export", "phantom", "segment", "register", "control", "run", "report", "study", "indices",
               "edit", "config")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="heartsteer",
        description="Patient-specific heart simulation with localized optimal control.",
    )
    parser.add_argument("--version", action="version", version=f"heartsteer {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f"heartsteer.cli.{name}").register(subparsers)
    return parser



def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except HeartsteerError as exc:
        print(f"heartsteer {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"heartsteer {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception:  # an internal error: keep the traceback for the bug report
        traceback.print_exc()
        return 1
    return int(result or 0)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
