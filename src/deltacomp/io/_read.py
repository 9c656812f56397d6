"""Reading text input safely: bounded lines, cells and columns, no hang on a FIFO, strict numbers.

Everything here reads bytes in blocks and checks each block before anything grows with it, so a
hostile input (``/dev/zero``, binary data on standard input, a line of a million cells) is refused
after at most one block (:data:`READ_BLOCK_BYTES`) instead of filling memory or the CPU.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import stat
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from ..exceptions import InputFileError

#: Longest line (bytes, line ending included) of a CSV input. A row of points is ~60 bytes and
#: 10,000 numeric cells of 25 characters are 250 KB, so 1 MiB leaves room for long pass-through
#: text while refusing ``/dev/zero``-like input after reading one block.
MAX_LINE_BYTES = 1 << 20
#: Longest cell (characters). A number needs at most ~25; 64 KiB leaves room for any label and
#: stays below the ``csv`` module's own field limit (131,072), whose error is not one-line.
MAX_CELL_CHARS = 1 << 16
#: Most columns a CSV header or row may have. Real files have a few dozen; 10,000 bounds the
#: per-row work (checks are O(columns) with sets and dicts) while refusing a 100,000-cell line.
MAX_COLUMNS = 10_000
#: Bytes read at a time (the bound on what is read before a check can refuse an input).
READ_BLOCK_BYTES = 1 << 20


def is_plain_number(cell: str) -> bool:
    """Whether ``float(cell)`` accepts ``cell`` only by the plain ASCII grammar (decimal or
    scientific notation, ``inf``/``infinity``/``nan`` in any case, with a sign): ``float()`` also
    takes non-ASCII digits (``'١٢٣'``) and underscores (``'1_000'``), which a data file should not
    contain. ``cell`` is expected already stripped of surrounding whitespace."""
    return cell.isascii() and "_" not in cell


_NUMBER = re.compile(
    r"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|inf(?:inity)?|nan)",
    re.ASCII | re.IGNORECASE,
)


def parse_number(cell: str) -> float:
    """``cell`` (surrounding whitespace allowed) as a float by the plain ASCII grammar; raises
    ``ValueError`` otherwise (see :func:`is_plain_number`)."""
    c = cell.strip()
    if not is_plain_number(c) or _NUMBER.fullmatch(c) is None:
        raise ValueError(cell)
    return float(c)


#: The ASCII characters ``str.strip()`` removes: Arrow trims exactly these before its parser
#: (other Unicode spaces make Arrow fail, and the Python path then decides as ``strip`` does).
ASCII_SPACE = " \t\n\r\x0b\x0c\x1c\x1d\x1e\x1f"


def arrow_cast(values, target):
    """``pyarrow.compute.cast(values, target)`` (a safe cast) without importing
    ``pyarrow.compute``: the same kernel, called through ``pyarrow._compute``, whose Python layer
    ``pyarrow.compute`` generates a wrapper for every compute function when imported (~30 ms of a
    point-file command's start-up on the 2-core Xeon VM: ``python -X importtime``). Falls back
    to ``pyarrow.compute`` should that module move."""
    try:
        from pyarrow._compute import CastOptions, call_function
    except ImportError:  # pragma: no cover - another pyarrow layout
        import pyarrow.compute as pc

        return pc.cast(values, target)
    return call_function("cast", [values], CastOptions.safe(target))


def fast_floats(cells) -> "NDArray[np.float64] | None":
    """An Arrow string array parsed as float64 by Arrow's exact parser (fast_float), with the
    grammar of :func:`parse_number` (tested to agree cell by cell); None if some cell is not a
    number (the caller then names it in Python)."""
    import pyarrow as pa

    try:
        return np.asarray(arrow_cast(cells, pa.float64()), dtype=np.float64)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        pass
    import pyarrow.compute as pc

    try:
        return np.asarray(pc.cast(pc.utf8_trim(cells, ASCII_SPACE), pa.float64()), dtype=np.float64)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return None


# --------------------------------------------------------------------------- opening inputs
def open_input(path: str | Path, kind: str = "CSV") -> tuple[str, BinaryIO]:
    """``(name for messages, binary file)`` of an input (``'-'``: standard input).

    A FIFO (or any non-regular file) is opened without blocking first: a FIFO with no writer
    (which would make ``open`` wait forever) is refused; once a writer is there, reads block as
    usual. A missing or unreadable file raises :class:`InputFileError` naming it.
    """
    if str(path) == "-":
        buf = getattr(sys.stdin, "buffer", None)
        if sys.stdin is None:
            raise InputFileError("<stdin>: standard input is closed")
        if buf is None:  # a text stream (tests, embedding): encode it back
            return "<stdin>", io.BytesIO(sys.stdin.read().encode("utf-8"))
        return "<stdin>", buf
    p = Path(path)
    name = str(p)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InputFileError(f"{name}: {kind} file not found") from None
    except IsADirectoryError:
        raise InputFileError(f"{name}: is a directory, not a {kind} file") from None
    except OSError as exc:
        raise InputFileError(f"{name}: cannot read {kind} file: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise InputFileError(f"{name}: is a directory, not a {kind} file")
        first = b""
        if stat.S_ISFIFO(st.st_mode):
            # non-blocking read: b'' means no writer has the FIFO open (a blocking open or
            # read would wait for one forever), EAGAIN means a writer is there, data to come
            try:
                first = os.read(fd, READ_BLOCK_BYTES)
            except BlockingIOError:
                pass
            else:
                if not first:
                    raise InputFileError(f"{name}: a FIFO with no writer (nothing to read); "
                                         "start the program that writes it first")
        os.set_blocking(fd, True)
        fh = os.fdopen(fd, "rb", buffering=0)
    except BaseException:
        os.close(fd)
        raise
    if first:
        return name, _Prefixed(first, fh)  # type: ignore[return-value]
    return name, fh  # type: ignore[return-value]


class _Prefixed(io.RawIOBase):
    """A binary stream that yields ``head`` before the rest of ``fh``."""

    def __init__(self, head: bytes, fh: BinaryIO):
        self._head, self._fh = head, fh

    def readable(self) -> bool:
        return True

    def read(self, n: int = -1) -> bytes:
        if self._head:
            out, self._head = self._head, b""
            return out
        return self._fh.read(n)

    def close(self) -> None:
        self._fh.close()
        super().close()


def read_block(fh: BinaryIO, n: int = READ_BLOCK_BYTES) -> bytes:
    """Up to ``n`` bytes (fewer only at the end of the input)."""
    parts, got = [], 0
    while got < n:
        b = fh.read(n - got)
        if not b:
            break
        parts.append(b)
        got += len(b)
    return b"".join(parts)


def check_block(source: str, block: bytes, first_line: int, carried: int) -> int:
    """Refuse binary data and over-long lines in ``block`` (the input's bytes that follow a
    partial line of ``carried`` bytes starting at line ``first_line``); returns the length of
    the block's last, unterminated line (0 if it ends with a newline)."""
    nul = block.find(b"\0")
    if nul >= 0:
        line = first_line + block.count(b"\n", 0, nul)
        raise InputFileError(f"{source}: line {line}: binary data (a NUL byte), not a CSV text file")
    if carried + len(block) <= MAX_LINE_BYTES:
        return carried + len(block) if block.rfind(b"\n") < 0 else len(block) - block.rfind(b"\n") - 1
    # fast path: a line longer than MAX_LINE_BYTES covers a whole aligned window of half that
    # size, so when every such window holds a newline (a memchr each) no line is too long
    half = MAX_LINE_BYTES // 2
    if carried < half and all(block.find(b"\n", k, k + half) >= 0
                              for k in range(0, len(block) - half + 1, half)):
        last = block.rfind(b"\n")
        tail = len(block) - last - 1
        if tail <= half:
            return tail
    a = np.frombuffer(block, dtype=np.uint8)
    nl = np.flatnonzero(a == 10)
    if nl.size == 0:
        longest, lineno, tail = carried + len(block), first_line, carried + len(block)
    else:
        lengths = np.diff(nl, prepend=-1)  # each terminated line's bytes, its newline included
        lengths[0] += carried
        k = int(np.argmax(lengths))
        longest, lineno = int(lengths[k]), first_line + k
        tail = len(block) - int(nl[-1]) - 1
        if tail > longest:
            longest, lineno = tail, first_line + nl.size
    if longest > MAX_LINE_BYTES:
        raise InputFileError(f"{source}: line {lineno} is longer than {MAX_LINE_BYTES:,} bytes "
                             "(the limit of a CSV line; binary data?)")
    return tail


def read_text_bounded(source: str, fh: BinaryIO) -> str:
    """The whole UTF-8 text of ``fh`` (a byte-order mark dropped) after checking every block
    with :func:`check_block`."""
    parts: list[bytes] = []
    line, carried = 1, 0
    while True:
        block = read_block(fh)
        if not block:
            break
        carried = check_block(source, block, line, carried)
        line += block.count(b"\n")
        parts.append(block)
    data = b"".join(parts)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputFileError(f"{source}: line {line}: not a UTF-8 text file (binary data?)") from None


# --------------------------------------------------------------------------- header and rows
def check_header(source: str, header: list[str], lineno: int) -> dict[str, int]:
    """``{name: index}`` of a header row (cells already stripped); refuses too many columns and
    duplicate names (in O(n))."""
    if len(header) > MAX_COLUMNS:
        raise InputFileError(f"{source}: line {lineno}: the header has {len(header):,} columns, "
                             f"more than the limit of {MAX_COLUMNS:,}")
    index: dict[str, int] = {}
    dup: set[str] = set()
    for i, c in enumerate(header):
        if c in index:
            dup.add(c)
        else:
            index[c] = i
    if dup:
        raise InputFileError(f"{source}: duplicate column name(s) {sorted(dup)} in the header")
    return index


def check_cells(source: str, row: list[str], lineno: int, header: list[str] | None) -> None:
    """Refuse a row with too many cells or an over-long cell (naming the line and column)."""
    if len(row) > MAX_COLUMNS:
        raise InputFileError(f"{source}: line {lineno} has {len(row):,} cells, more than the limit "
                             f"of {MAX_COLUMNS:,}")
    for i, c in enumerate(row):
        if len(c) > MAX_CELL_CHARS:
            col = f"column '{header[i]}'" if header is not None and i < len(header) else f"cell {i + 1}"
            raise InputFileError(f"{source}: line {lineno}, {col}: the cell has {len(c):,} "
                                 f"characters, more than the limit of {MAX_CELL_CHARS:,}")


def is_skipped(row: list[str]) -> bool:
    """A blank row (every cell empty after stripping) or a comment (first cell starts with ``#``)."""
    return not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#")


def csv_rows(source: str, text: str) -> Iterator[tuple[list[str], int]]:
    """``(cells, line number)`` of every row of ``text`` by the ``csv`` module, its errors (an
    unterminated quote, a cell beyond its field limit) as one-line :class:`InputFileError`."""
    reader = csv.reader(io.StringIO(text))
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            if "field larger than field limit" in str(exc):
                raise InputFileError(f"{source}: line {reader.line_num}: a cell is longer than the "
                                     f"limit of {MAX_CELL_CHARS:,} characters") from None
            raise InputFileError(f"{source}: line {reader.line_num}: not valid CSV: {exc}") from None
        yield row, reader.line_num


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

    def _index(self) -> dict[str, int]:
        # the column lookup as a dict (O(1) per name); the header has no duplicates
        return {c: i for i, c in enumerate(self.columns)}

    def has(self, *names: str) -> bool:
        cols = set(self.columns)
        return all(n in cols for n in names)

    def require(self, names: Sequence[str]) -> None:
        cols = set(self.columns)
        missing = [n for n in names if n not in cols]
        if missing:
            raise InputFileError(
                f"{self.source}: missing column(s) {missing}; the header has {self.columns}"
            )

    def floats(self, names: Sequence[str], *, allow_nan: bool = False) -> NDArray[np.float64]:
        """The named columns as a float array ``(n_rows, len(names))``; bad cells name the
        row and the column. Numbers are plain ASCII decimal or scientific notation (or
        ``inf``/``nan`` spellings when ``allow_nan``); see :func:`parse_number`."""
        self.require(names)
        index = self._index()
        idx = [index[n] for n in names]
        out = np.empty((len(self.rows), len(names)))
        if self.rows:
            import pyarrow as pa

            # compiled parsing of each column; any bad cell sends the whole table to the
            # row-by-row loop below, which names the first one (row-major) as it always has
            for k, ci in enumerate(idx):
                v = fast_floats(pa.array([row[ci] for row in self.rows], pa.string()))
                if v is None or (not allow_nan and not np.isfinite(v).all()):
                    break
                out[:, k] = v
            else:
                return out
        for r, row in enumerate(self.rows):
            for k, (ci, name) in enumerate(zip(idx, names)):
                cell = row[ci].strip()
                try:
                    v = parse_number(cell)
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


def read_csv(path: str | Path, *, required: Sequence[str] = (), min_rows: int = 1) -> CsvTable:
    """Read a CSV file (``'-'`` for standard input) into a :class:`CsvTable`.

    Raises :class:`InputFileError` for a missing or empty file, a missing header or required
    column, duplicate column names, rows whose cell count differs from the header's, binary
    data, and lines, cells or column counts beyond :data:`MAX_LINE_BYTES`,
    :data:`MAX_CELL_CHARS`, :data:`MAX_COLUMNS`. For files of any size use the chunked
    :func:`deltacomp.io.read_chunks`, which holds one chunk in memory.
    """
    source, fh = open_input(path)
    try:
        text = read_text_bounded(source, fh)
    except OSError as exc:
        raise InputFileError(f"{source}: cannot read CSV file: {exc.strerror or exc}") from None
    finally:
        if fh is not getattr(sys.stdin, "buffer", None):
            fh.close()
    header: list[str] | None = None
    rows: list[list[str]] = []
    lines: list[int] = []
    for row, lineno in csv_rows(source, text):
        check_cells(source, row, lineno, header)
        if is_skipped(row):
            continue
        if header is None:
            header = [c.strip() for c in row]
            check_header(source, header, lineno)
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


# --------------------------------------------------------------------------- TOML
def read_text_file(path: str | Path, error: type[Exception], kind: str) -> str:
    """The UTF-8 text of a (small) file, a byte-order mark dropped; a missing, unreadable,
    binary or over-long file raises ``error`` naming it."""
    try:
        _, fh = open_input(path, kind)
    except InputFileError as exc:
        raise error(str(exc)) from None
    p = str(Path(path))
    try:
        with fh:
            text = read_text_bounded(p, fh)
    except InputFileError as exc:
        raise error(str(exc).replace("not a CSV text file", f"not a {kind} file")) from None
    except OSError as exc:
        raise error(f"{p}: cannot read {kind} file: {exc.strerror}") from None
    return text


def parse_toml(text: str, source: str) -> dict:
    """Parse TOML text (a leading UTF-8 byte-order mark is accepted); invalid TOML raises
    :class:`RobotFileError` naming ``source``."""
    import tomllib

    from ..exceptions import RobotFileError

    try:
        return tomllib.loads(text.removeprefix("\ufeff"))
    except tomllib.TOMLDecodeError as exc:
        raise RobotFileError(f"{source}: not valid TOML: {exc}") from None


def read_toml_text(path: str | Path, kind: str) -> str:
    """The text of a TOML file of ``kind`` ('robot', 'tolerance'), a byte-order mark dropped; a
    missing or unreadable file raises :class:`RobotFileError` naming it."""
    from ..exceptions import RobotFileError

    return read_text_file(path, RobotFileError, kind)


__all__ = [
    "CsvTable", "read_csv", "parse_toml", "read_toml_text", "parse_number", "is_plain_number",
    "MAX_LINE_BYTES", "MAX_CELL_CHARS", "MAX_COLUMNS", "READ_BLOCK_BYTES",
]
