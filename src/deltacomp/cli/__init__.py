"""Command-line interface: ``deltacomp <command> ...`` (also ``python -m deltacomp``).

Each command lives in its own module with a ``register(subparsers)`` function; this module only
assembles them and turns library errors into one clear line on stderr and a non-zero exit code.
"""

from __future__ import annotations

import argparse
import contextvars
import sys
from typing import Sequence

from ..exceptions import DeltaCompError

#: Command modules, in the order ``--help`` lists them.
COMMAND_MODULES = ("kin", "errors", "compensate", "paper", "calibrate", "tolerance")


def build_parser() -> argparse.ArgumentParser:
    from importlib import import_module

    from .. import __version__

    parser = argparse.ArgumentParser(
        prog="deltacomp",
        description="Error analysis, calibration and driving-angle compensation of rotary Delta "
        "robots (Shang et al. 2019). Lengths in mm, angles as each option or column says.",
    )
    parser.add_argument("--version", action="version", version=f"deltacomp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        # each command in a context of its own: one that selects the NumPy path for a small
        # input (backends.select) changes nothing outside it
        return int(contextvars.copy_context().run(args.func, args) or 0)
    except DeltaCompError as exc:
        print(f"deltacomp {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # e.g. `deltacomp ik ... --out - | head`
        return 1
    except OSError as exc:  # a file the checks could not foresee (permissions, disk full, ...)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"deltacomp {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"deltacomp {args.command}: interrupted", file=sys.stderr)
        return 130
