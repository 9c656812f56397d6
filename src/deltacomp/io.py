"""CSV, JSON and file I/O: validated reading with row/column messages, atomic writing.

CSV files may start with comment lines beginning with ``#``; the first other line is the header.
Data rows are numbered from 1 (the first row after the header) in every message, and the file's
line number is given too.

Every file deltacomp writes goes through :func:`atomic_write_bytes` (text: :func:`atomic_write_text`,
CSV: :func:`write_csv`, JSON: :func:`write_json`, figures: :func:`deltacomp.plotting.save_figure`):
a temporary file ``.NAME.XXXXXXXX.tmp`` beside it, then a rename, so a failure (or Ctrl-C) never
leaves a partial or overwritten file. A folder of outputs is written the same way by
:class:`OutputFolder` (temporary sibling folder ``.NAME.XXXXXXXX.tmp``). A temporary that a killed
process left behind is recognisable by that name; deltacomp never deletes one it did not create.
JSON is written by one encoder, :func:`json_safe` / :func:`to_json`.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from .exceptions import DeltaCompError, InputFileError

__all__ = [
    "CsvTable",
    "read_csv",
    "write_csv",
    "atomic_write_text",
    "atomic_write_bytes",
    "json_safe",
    "to_json",
    "write_json",
    "OutputFolder",
    "format_number",
    "parse_toml",
    "read_toml_text",
]


@dataclass(frozen=True)
class CsvTable:
    """A CSV file read as text: header, rows of cells, and where each row came from.

    Attributes
    ----------
    source : str
        File name (or ``<stdin>``) for messages.
    columns : list of str
    rows : list of list of str
    lines : list of int
        1-based line number in the file of each data row.
    """

    source: str
    columns: list[str]
    rows: list[list[str]]
    lines: list[int]

    def __len__(self) -> int:
        return len(self.rows)

    def where(self, row_index: int) -> str:
        """``'file: data row N (line L)'`` for a 0-based row index."""
        return f"{self.source}: data row {row_index + 1} (line {self.lines[row_index]})"

    def has(self, *names: str) -> bool:
        return all(n in self.columns for n in names)

    def require(self, names: Sequence[str]) -> None:
        missing = [n for n in names if n not in self.columns]
        if missing:
            raise InputFileError(
                f"{self.source}: missing column(s) {missing}; the header has {self.columns}"
            )

    def floats(self, names: Sequence[str], *, allow_nan: bool = False) -> NDArray[np.float64]:
        """The named columns as a float array ``(n_rows, len(names))``; bad cells name the
        row and the column."""
        self.require(names)
        idx = [self.columns.index(n) for n in names]
        out = np.empty((len(self.rows), len(names)))
        for r, row in enumerate(self.rows):
            for k, (ci, name) in enumerate(zip(idx, names)):
                cell = row[ci].strip()
                try:
                    v = float(cell)
                except ValueError:
                    raise InputFileError(
                        f"{self.where(r)}, column '{name}': {cell!r} is not a number"
                    ) from None
                if not allow_nan and not math.isfinite(v):
                    raise InputFileError(
                        f"{self.where(r)}, column '{name}': {cell!r} is not a finite number"
                    )
                out[r, k] = v
        return out


def _read_text(path: str | Path, error: type[Exception], kind: str, encoding: str = "utf-8") -> str:
    """The text of a file; a missing, unreadable or non-UTF-8 file raises ``error`` naming it."""
    p = Path(path)
    try:
        return p.read_text(encoding=encoding)
    except FileNotFoundError:
        raise error(f"{p}: {kind} file not found") from None
    except IsADirectoryError:
        raise error(f"{p}: is a directory, not a {kind} file") from None
    except UnicodeDecodeError:
        raise error(f"{p}: not a UTF-8 text file") from None
    except OSError as exc:
        raise error(f"{p}: cannot read {kind} file: {exc.strerror}") from None


def _open_text(path: str | Path) -> tuple[str, str]:
    if str(path) == "-":
        return "<stdin>", sys.stdin.read()
    return str(Path(path)), _read_text(path, InputFileError, "CSV", encoding="utf-8-sig")


def read_csv(path: str | Path, *, required: Sequence[str] = (), min_rows: int = 1) -> CsvTable:
    """Read a CSV file (``'-'`` for standard input) into a :class:`CsvTable`.

    Raises :class:`InputFileError` for a missing or empty file, a missing header or required
    column, duplicate column names, or rows whose cell count differs from the header's.
    """
    source, text = _open_text(path)
    header: list[str] | None = None
    rows: list[list[str]] = []
    lines: list[int] = []
    reader = csv.reader(io.StringIO(text))
    for row in reader:
        lineno = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [c.strip() for c in row]
            dup = sorted({c for c in header if header.count(c) > 1})
            if dup:
                raise InputFileError(f"{source}: duplicate column name(s) {dup} in the header")
            continue
        if len(row) != len(header):
            raise InputFileError(
                f"{source}: data row {len(rows) + 1} (line {lineno}) has {len(row)} cells, "
                f"the header has {len(header)}"
            )
        rows.append(row)
        lines.append(lineno)
    if header is None:
        raise InputFileError(f"{source}: empty file (no header row)")
    table = CsvTable(source=source, columns=header, rows=rows, lines=lines)
    table.require(required)
    if len(rows) < min_rows:
        raise InputFileError(f"{source}: no data rows (need at least {min_rows})")
    return table


def parse_toml(text: str, source: str) -> dict:
    """Parse TOML text; invalid TOML raises :class:`RobotFileError` naming ``source``."""
    import tomllib

    from .exceptions import RobotFileError

    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotFileError(f"{source}: not valid TOML: {exc}") from None


def read_toml_text(path: str | Path, kind: str) -> str:
    """The text of a TOML file of ``kind`` ('robot', 'tolerance'); a missing or unreadable file
    raises :class:`RobotFileError` naming it."""
    from .exceptions import RobotFileError

    return _read_text(path, RobotFileError, kind)


def format_number(v: float) -> str:
    """Shortest text that reads back as exactly the same float (17 significant digits at most)."""
    v = float(v)
    if math.isnan(v):
        return "nan"
    return repr(v)


def _render_csv(columns: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow(
            [format_number(c) if isinstance(c, (float, np.floating)) else c for c in row]
        )
    return buf.getvalue()


def check_output_file(path: str | Path) -> Path:
    """The folder an output file goes into, after checking that it exists and that ``path`` is
    not itself a folder (:class:`InputFileError` naming the path otherwise)."""
    p = Path(path)
    directory = p.parent if str(p.parent) else Path(".")
    if not directory.is_dir():
        raise InputFileError(f"{p}: the output folder {directory} does not exist")
    if p.is_dir():
        raise InputFileError(f"{p}: is a folder; give a file name")
    return directory


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) back during the renames that put outputs into place, so an interrupt
    cannot leave a folder half-replaced; a SIGINT that came meanwhile is delivered right after
    (``KeyboardInterrupt`` with Python's default handler). Only the main thread can do this, and
    only when the current handler is known to Python; otherwise the block runs unprotected."""
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or previous is None:
        yield
        return
    received: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received:
            signal.raise_signal(signal.SIGINT)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (``'-'``: standard output) via a temporary file
    ``.NAME.XXXXXXXX.tmp`` in the same folder and a rename, so a failure never leaves a partial
    or overwritten file. The file gets the mode a plain ``open()`` would give it."""
    if str(path) == "-":
        sys.stdout.flush()
        sys.stdout.buffer.write(data)
        sys.stdout.buffer.flush()
        return
    p = Path(path)
    directory = check_output_file(p)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=directory)
    try:
        # mkstemp creates 0600; give the file the mode a plain open() would (0666 & ~umask)
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` (``'-'``: standard output) with
    :func:`atomic_write_bytes`."""
    if str(path) == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    atomic_write_bytes(path, text.encode("utf-8"))


# --------------------------------------------------------------------------- JSON
def _json_key(k: Any) -> Any:
    if isinstance(k, np.generic):
        k = k.item()
    return k if k is None or isinstance(k, (str, int, float, bool)) else str(k)


def json_safe(obj: Any) -> Any:
    """``obj`` in plain JSON types, the one convention of every JSON file deltacomp writes:
    dicts (keys that JSON cannot take become ``str``), lists and tuples recursively; numpy
    arrays to lists and numpy scalars to Python numbers and booleans; paths to ``str``; every
    non-finite float (NaN, inf) to ``None`` (``null``: JSON has no NaN); anything else as it is."""
    if isinstance(obj, dict):
        return {_json_key(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def to_json(obj: Any, *, indent: int | None = 2) -> str:
    """``obj`` as JSON text (after :func:`json_safe`; no trailing newline)."""
    return json.dumps(json_safe(obj), indent=indent, allow_nan=False)


def write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as JSON (:func:`to_json`, two-space indent, a final newline) atomically."""
    atomic_write_text(path, to_json(obj) + "\n")


# --------------------------------------------------------------------------- output folders
class OutputFolder:
    """Write a folder of outputs atomically: everything goes into a temporary sibling folder
    :attr:`path` (``.NAME.XXXXXXXX.tmp``), which :meth:`commit` renames into place; on failure
    (:meth:`abort`, or an exception in a ``with`` block) it is removed and nothing partial is
    left. Ctrl-C is held back during the renames of :meth:`commit`.

    Parameters
    ----------
    target : path
        The output folder. Its parent must exist, and it must not be something else than a
        folder.
    merge : bool
        False (default): the folder is one result. A non-empty existing ``target`` is refused
        unless ``overwrite``, and then replaced as a whole (moved aside to ``.NAME.XXXXXXXX.old``,
        which is removed after the new folder is in place). True: a new ``target`` is created by
        one rename; into an existing one each written file is moved (replacing a file of that
        name), other files are kept.
    overwrite : bool
        Replace a non-empty ``target`` (``merge=False`` only).
    hint : str
        What the refusal of a non-empty ``target`` suggests.
    """

    def __init__(self, target: str | Path, *, merge: bool = False, overwrite: bool = False,
                 hint: str = "overwrite=True replaces it"):
        self.target = Path(target)
        parent = self.target.parent if str(self.target.parent) else Path(".")
        if not parent.is_dir():
            raise DeltaCompError(f"{self.target}: the parent folder {parent} does not exist")
        self.merge, self.overwrite, self.hint = merge, overwrite, hint
        self._check()
        self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".tmp", dir=parent))

    def _check(self) -> None:
        t = self.target
        if t.exists() or t.is_symlink():
            if not t.is_dir():
                raise DeltaCompError(f"{t}: exists and is not a folder")
            if not self.merge and not self.overwrite and any(t.iterdir()):
                raise DeltaCompError(f"{t}: folder exists and is not empty ({self.hint})")

    def commit(self) -> None:
        """Put the written files into place (see the class); the temporary folder is gone after."""
        self._check()
        t, tmp = self.target, self.path
        # mkdtemp creates 0700; give the folder the mode a plain mkdir would (0777 & ~umask)
        os.chmod(tmp, 0o777 & ~_umask())
        old, placed = None, False
        try:
            with _sigint_deferred():
                if self.merge and t.exists():
                    for f in sorted(tmp.iterdir()):
                        os.replace(f, t / f.name)
                    tmp.rmdir()
                    return
                if t.exists():
                    if any(t.iterdir()):
                        old = Path(tempfile.mkdtemp(prefix=f".{t.name}.", suffix=".old", dir=t.parent))
                        os.rmdir(old)
                        os.rename(t, old)
                    else:
                        os.rmdir(t)
                try:
                    os.rename(tmp, t)
                except BaseException:
                    if old is not None:  # put the old folder back
                        os.rename(old, t)
                    raise
                placed = True
        finally:  # also when a held-back Ctrl-C is delivered at the end of the block
            if placed and old is not None:
                shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        """Remove the temporary folder and everything written into it."""
        shutil.rmtree(self.path, ignore_errors=True)

    def __enter__(self) -> "OutputFolder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
            return
        try:
            self.commit()
        except BaseException:
            self.abort()
            raise


def write_csv(
    path: str | Path,
    columns: Sequence[str],
    rows: Iterable[Sequence[object]],
    *,
    comment: str | None = None,
) -> None:
    """Write a CSV atomically; floats use :func:`format_number` (exact round trip)."""
    text = _render_csv(columns, rows)
    if comment:
        text = "".join(f"# {line}\n" for line in comment.splitlines()) + text
    atomic_write_text(path, text)


def columns_from_arrays(
    table: CsvTable | None, names: Sequence[str], arrays: Sequence[NDArray]
) -> tuple[list[str], list[list[object]]]:
    """Pass-through columns of ``table`` followed by new float columns ``names``.

    ``arrays`` are 1-D of length ``len(table)`` (or of the output length if ``table`` is None).
    A new name that already is an input column replaces that input column.
    """
    cols_in = [c for c in table.columns if c not in names] if table is not None else []
    keep = [table.columns.index(c) for c in cols_in] if table is not None else []
    n = len(arrays[0]) if arrays else (len(table) if table is not None else 0)
    out_rows: list[list[object]] = []
    for r in range(n):
        row: list[object] = [table.rows[r][k] for k in keep] if table is not None else []
        row.extend(a[r].item() if hasattr(a[r], "item") else a[r] for a in arrays)
        out_rows.append(row)
    return cols_in + list(names), out_rows
