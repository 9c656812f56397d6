"""Command-line interface: ``deltacomp <command> ...`` (also ``python -m deltacomp``).

Each command lives in its own module with a ``register(subparsers)`` function; this module only
assembles them and turns library errors into one clear line on stderr and a non-zero exit code.
"""

from __future__ import annotations

import argparse
import contextvars
import sys
from typing import NoReturn, Sequence

from ..exceptions import DeltaCompError

#: Command modules, in the order ``--help`` lists them.
COMMAND_MODULES = ("kin", "errors", "compensate", "gcode", "paper", "calibrate", "tolerance", "firmware",
                   "printer", "examples")

#: Each command's module, so that a call imports only the module of its command (measured on
#: the 2-core VM: building every command's parser imports the whole library, 0.1-0.4 s of a
#: ``deltacomp ik`` call); ``tests/test_streaming_startup.py`` checks it against the modules.
COMMANDS = {
    "ik": "kin", "fk": "kin", "trajectory": "kin", "frame": "kin",
    "errors": "errors", "sensitivity": "errors", "sources": "errors", "clearance": "errors",
    "compensate": "compensate", "gcode": "gcode", "paper": "paper",
    "calibrate": "calibrate", "simulate-measurements": "calibrate",
    "tolerance": "tolerance", "workspace": "tolerance",
    "export": "firmware", "import": "firmware", "printer": "printer", "examples": "examples",
}

#: The conventions every command follows (also in the README's command-line section).
CONVENTIONS = (
    "Conventions: --robot defaults to the built-in robot the command's job needs: paper-table2 "
    "(the paper's robot with Table 2's errors) for the commands that analyse or compensate a "
    "robot's errors (errors, sensitivity, sources, clearance, compensate, gcode, simulate-measurements), "
    "paper (the nominal design) for the others, printer (the built-in Delta 3D printer) for the "
    "printer job; each --help says its default. Outputs that "
    "deltacomp wrote before (any file; a folder carrying its marker file .deltacomp-output) are "
    "replaced without asking; a folder it did not make is never replaced (--overwrite is accepted "
    "and has no effect). Standard output carries only what a command is asked to produce (data "
    "with --out -, --json, the sources table, the printer job's summary); other summaries, "
    "progress and warnings go to standard error. Usage errors exit with 2, refused input with 1."
)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or with ``command`` (a name in :data:`COMMANDS`) a parser
    that knows only the commands of its module (the same options, help and messages for it)."""
    from importlib import import_module

    from .. import __version__
    from ._common import ArgumentParser

    parser = ArgumentParser(
        prog="deltacomp",
        description="Error analysis, calibration and driving-angle compensation of rotary Delta "
        "robots (Shang et al. 2019). Lengths in mm, angles as each option or column says.",
        epilog=CONVENTIONS,
    )
    parser.add_argument("--version", action="version", version=f"deltacomp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    modules = COMMAND_MODULES if command is None else (COMMANDS[command],)
    for name in modules:
        import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # a known command first: only its module is imported; anything else (no command, --help,
    # --version, a misspelt command and its did-you-mean) gets the full parser
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else None)
    args = parser.parse_args(argv)
    from ..backends import skip_numba_blas_probe
    from ..io import Terminated, sigterm_as_exception

    skip_numba_blas_probe()  # this process is deltacomp's: ~0.2 s off the first kernel call

    try:
        # SIGTERM raises Terminated (a KeyboardInterrupt) so that every cleanup of Ctrl-C runs:
        # temporaries removed, an old output kept
        with sigterm_as_exception():
            # each command in a context of its own: one that selects the NumPy path for a small
            # input (backends.select) changes nothing outside it
            return int(contextvars.copy_context().run(args.func, args) or 0)
    except DeltaCompError as exc:
        print(f"deltacomp {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # e.g. `deltacomp ik ... --out - | head`: the reader stopped early
        import os

        try:  # stdout to /dev/null: the interpreter's final flush would fail (and print) again
            fd = os.open(os.devnull, os.O_WRONLY)
            os.dup2(fd, sys.stdout.fileno())
            os.close(fd)
        except (OSError, AttributeError, ValueError):
            pass
        return 141  # what the shell shows for a process ended by SIGPIPE
    except OSError as exc:  # a file the checks could not foresee (permissions, disk full, ...)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"deltacomp {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
    except Terminated as exc:
        print(f"deltacomp {args.command}: terminated{_after(exc)}", file=sys.stderr)
        return 143
    except KeyboardInterrupt as exc:
        print(f"deltacomp {args.command}: interrupted{_after(exc)}", file=sys.stderr)
        return 130


def _after(exc: BaseException) -> str:
    """What an interrupt that came as the outputs were put into place leaves done (its notes,
    see :func:`deltacomp.io.signals_deferred`): ``' (after the output was written: out.csv is
    complete and in place)'``, or nothing."""
    notes = getattr(exc, "__notes__", None)
    return f" (after the output was written: {'; '.join(notes)})" if notes else ""


def run() -> NoReturn:
    """The ``deltacomp`` console script (and ``python -m deltacomp``): :func:`main`, then the
    process ends without the interpreter's teardown.

    The teardown frees every object one by one (garbage collection over numba's and LLVM's
    many objects), work that ending the process does at once: 0.72-0.88 s against 0.56-0.68 s
    for a process that ran ``robot.solve_inverse`` on 20,000 points (the command in
    docs/performance.md, "Start-up, teardown"). What the teardown does that matters
    still happens, in the interpreter's order: threading's shutdown (non-daemon threads joined,
    ``concurrent.futures`` pools), the ``atexit`` handlers (temporary folders, Dask), then the
    flush of standard output and error; output files are complete and renamed before
    :func:`main` returns. A failed flush of standard output after a command that succeeded
    exits 120 with one line on standard error (141, silently, for a closed pipe, as
    :func:`main` does); after a command that failed, its own exit code and message stand. The
    usual exit is kept where this process is not deltacomp's own (see :func:`_owns_process`:
    deltacomp run by another program with ``runpy`` or from ``python -c``) or where something
    watches it (a profiler, tracer or debugger: ``python -m cProfile -m deltacomp`` still
    writes its profile)."""
    import atexit
    import os
    import threading

    owns = _owns_process(sys._getframe(1))  # decided before main: its code may import anything
    rc = main()
    # the interpreter's own order: threading's hooks (non-daemon threads joined), then atexit
    shutdown = getattr(threading, "_shutdown", None)
    run_exitfuncs = getattr(atexit, "_run_exitfuncs", None)
    if shutdown is None or run_exitfuncs is None or not owns or _watched():
        sys.exit(rc)
    shutdown()
    run_exitfuncs()
    try:
        if sys.stdout is not None:
            sys.stdout.flush()
    except BrokenPipeError:
        rc = rc or 141
    except (OSError, ValueError) as exc:
        if not rc:  # a failed command has said what failed (the same full disk, say)
            cmd = sys.argv[1] if len(sys.argv) > 1 and sys.argv[1] in COMMANDS else None
            print(f"deltacomp{' ' + cmd if cmd else ''}: error: standard output: "
                  f"{getattr(exc, 'strerror', None) or exc}", file=sys.stderr)
            rc = 120
    try:
        if sys.stderr is not None:
            sys.stderr.flush()
    except (OSError, ValueError):
        rc = rc or 120
    os._exit(rc)


def _owns_process(caller) -> bool:
    """Whether ``run`` was called as the program itself: by the console script's module, the
    outermost frame (its file ``sys.argv[0]``), or by ``deltacomp/__main__.py`` run by the
    interpreter's ``-m`` (the outermost frames runpy's ``_run_module_as_main`` and
    ``_run_code``). Anything else (``runpy.run_module`` from a program, ``python -c``, a
    debugger or profiler running the module) has frames of its own around it."""
    import os

    chain = []
    f = caller
    while f is not None:
        chain.append(f)
        f = f.f_back
    if len(chain) == 1:  # the console script: `sys.exit(run())` in its module
        code = caller.f_code
        return (caller.f_globals.get("run") is run and code.co_name == "<module>"
                and os.path.realpath(code.co_filename) == os.path.realpath(sys.argv[0]))
    if len(chain) == 3:  # python -m deltacomp
        names = [f.f_code.co_name for f in chain[1:]]
        files = {os.path.basename(f.f_code.co_filename) for f in chain[1:]}
        spec = caller.f_globals.get("__spec__")
        return (names == ["_run_code", "_run_module_as_main"]
                and files <= {"runpy.py", "<frozen runpy>"}  # frozen from Python 3.11
                and getattr(spec, "name", None) == "deltacomp.__main__")
    return False


def _watched() -> bool:
    """Whether a tracer, profiler, ``sys.monitoring`` tool or debugger is in the process."""
    if sys.gettrace() is not None or sys.getprofile() is not None or "bdb" in sys.modules:
        return True
    monitoring = getattr(sys, "monitoring", None)  # Python >= 3.12
    return monitoring is not None and any(monitoring.get_tool(i) is not None for i in range(6))
