"""CSV and file I/O: validated reading with row/column messages, atomic writing.

CSV files may start with comment lines beginning with ``#``; the first other line is the header.
Data rows are numbered from 1 (the first row after the header) in every message, and the file's
line number is given too.
"""

from __future__ import annotations

import csv
import io
import math
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from .exceptions import InputFileError

__all__ = [
    "CsvTable",
    "read_csv",
    "write_csv",
    "atomic_write_text",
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


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` (``'-'``: standard output) via a temporary file and a rename,
    so a failure never leaves a partial or overwritten file."""
    if str(path) == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    p = Path(path)
    directory = check_output_file(p)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=directory)
    try:
        # mkstemp creates 0600; give the file the mode a plain open() would (0666 & ~umask)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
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
