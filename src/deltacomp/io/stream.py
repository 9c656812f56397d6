"""Chunked, columnar reading and writing of point files (CSV or ``.parquet``) in bounded memory.

Reading: :func:`read_chunks` opens a file and checks its header at once (so a command can set up
its output before any data), then yields :class:`Chunk` objects of at most ``chunk_rows`` rows:
the requested float columns as one ``(n, k)`` float64 array, every input column as Arrow text
exactly as in the input (for pass-through), and each row's data-row number and file line, so a
bad cell in any chunk is named by its data row, line and column as :func:`read_csv` does.
Comment (``#``) and blank lines are skipped, the header is validated, and numbers follow the
same plain ASCII grammar (:func:`deltacomp.io.parse_number`). Lines are found and filtered with
NumPy over the raw bytes; the cells are split and converted by ``pyarrow.csv`` and
``pyarrow.compute`` in compiled code; Python only looks at the rare lines that may be comments
or blank rows, and at a failing cell to name it.

Writing: :class:`ChunkWriter` writes the header, then each chunk, to a temporary and puts the
file into place at the end (:class:`deltacomp.io.AtomicOutput`: nothing at the target if any
chunk fails, on Ctrl-C or SIGTERM; ``'-'`` is standard output, spooled the same way). Floats are
written as the shortest text that reads back as the same float, by Arrow's cast to string
(``1.0`` is written ``1``, ``1e-07`` as ``1e-7``: the digits are those of ``repr``, the layout
is Arrow's); pass-through text is written as it came (quoted only where CSV needs it).

Converting a point-file command (ik, fk, errors, ...) to streaming::

    with read_chunks(args.inp, POINT_COLUMNS) as reader, \\
            ChunkWriter(args.out, out_columns(reader.columns)) as writer:
        for chunk in reader:
            theta = robot.inverse(chunk.floats)            # (n, 3)
            writer.write(chunk.passthrough(drop=NEW) | {"theta1_deg": ..., ...})

A failure in any chunk (raise a :class:`DeltaCompError` naming ``chunk.where(i)``) leaves no
output; reductions (counts of unreachable rows, summaries) are accumulated over the chunks.
"""

from __future__ import annotations

import io
import queue
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .._chains import is_masked_array
from ..exceptions import InputFileError
from ._atomic import AtomicOutput, CommitOnExit, _named
from ._read import (
    MAX_CELL_CHARS,
    READ_BLOCK_BYTES,
    arrow_cast,
    check_block,
    check_cells,
    check_header,
    csv_rows,
    fast_floats,
    is_skipped,
    open_input,
    parse_number,
    read_block,
)

#: Rows per chunk by default. Measured (benchmarks/bench_io.py's case, 1e6 rows x 6 columns,
#: 2-core Xeon VM): 2**16 rows peak at ~200 MB RSS (~90 MB of it is importing deltacomp) at
#: the same speed as 2**18 rows, which peak at ~340 MB (Arrow's pool holds 4x more).
DEFAULT_CHUNK_ROWS = 1 << 16
#: Bytes read at a time by the CSV reader (> the line limit, so a block holds a whole line);
#: 4 MiB holds ~40,000 rows of 6 full-precision numbers.
CSV_BLOCK_BYTES = 4 * READ_BLOCK_BYTES


#: The first bytes of a line that may be a comment or a blank row (checked one by one).
_SUSPECT_FIRST = b'#\n\r \t,"'
_SUSPECT_BYTE = np.zeros(256, dtype=bool)
_SUSPECT_BYTE[np.frombuffer(_SUSPECT_FIRST, dtype=np.uint8)] = True


def is_parquet(path: str | Path) -> bool:
    """Whether ``path`` names a Parquet file (by its ending ``.parquet``)."""
    return str(path).lower().endswith(".parquet")


@dataclass(frozen=True)
class Chunk:
    """Consecutive data rows of an input file.

    Attributes
    ----------
    source : str
        File name (or ``<stdin>``) for messages.
    float_columns : tuple of str
        The columns of :attr:`floats`.
    floats : ndarray, shape (n, len(float_columns))
        The requested columns as float64 (mm, deg: as their names say).
    table : pyarrow.Table
        Every input column, in the input's order: text exactly as in the CSV input (quotes
        removed as CSV does); a Parquet file's columns with their own types.
    rows : ndarray of int64, shape (n,)
        1-based data-row numbers (counted over the whole file).
    lines : ndarray of int64, shape (n,) or None
        1-based line numbers in the file (None for Parquet).
    """

    source: str
    float_columns: tuple[str, ...]
    floats: NDArray[np.float64]
    table: Any
    rows: NDArray[np.int64]
    lines: NDArray[np.int64] | None = field(default=None)

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def columns(self) -> list[str]:
        return list(self.table.column_names)

    def where(self, i: int) -> str:
        """``'file: data row N (line L)'`` for the chunk's 0-based row ``i``."""
        s = f"{self.source}: data row {int(self.rows[i])}"
        return s + (f" (line {int(self.lines[i])})" if self.lines is not None else "")

    def text(self, name: str) -> list[str]:
        """The cells of column ``name`` as Python strings."""
        import pyarrow.compute as pc

        import pyarrow as pa

        col = self.table.column(name)
        return (col if pa.types.is_string(col.type) else pc.cast(col, pa.string())).to_pylist()

    def column_floats(self, name: str, *, allow_nan: bool = False) -> NDArray[np.float64]:
        """Another column of the chunk as float64 ``(n,)``, checked as :attr:`floats` is (a bad
        cell named by its data row, line and column)."""
        if name not in self.table.column_names:
            raise InputFileError(f"{self.source}: missing column(s) {[name]}; the header has "
                                 f"{self.columns}")
        return _floats(self.source, self.table.column(name).combine_chunks(), name, self.where,
                       allow_nan)

    def passthrough(self, drop: Sequence[str] = ()) -> dict[str, Any]:
        """The input columns not in ``drop``, in order, as Arrow arrays (for :meth:`ChunkWriter.write`)."""
        d = set(drop)
        return {c: self.table.column(c) for c in self.table.column_names if c not in d}


# --------------------------------------------------------------------------- float columns
def _floats(source: str, col: Any, name: str, where, allow_nan: bool) -> NDArray[np.float64]:
    """One column as float64: Arrow's exact parser (fast_float) first; whitespace around a
    number is allowed; the first bad cell is found (in Python, only then) and named."""
    import pyarrow as pa

    if col.null_count:
        import pyarrow.compute as pc

        i = int(np.flatnonzero(np.asarray(pc.is_null(col)))[0])
        raise InputFileError(f"{where(i)}, column '{name}': empty cell (null) is not a number")
    if pa.types.is_floating(col.type) or pa.types.is_integer(col.type):
        v = np.asarray(arrow_cast(col, pa.float64()), dtype=np.float64)
    else:
        if not pa.types.is_string(col.type) and not pa.types.is_large_string(col.type):
            raise InputFileError(f"{source}: column '{name}' has type {col.type}, not numbers")
        v = fast_floats(col)
        if v is None:  # some cell Arrow refused: decide (and name it) cell by cell in Python
            v = np.empty(len(col))
            for i, cell in enumerate(col.to_pylist()):
                try:
                    v[i] = parse_number(cell)
                except ValueError:
                    raise InputFileError(
                        f"{where(i)}, column '{name}': {cell.strip()!r} is not a number"
                    ) from None
    if not allow_nan:
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            cell = col[i].as_py()
            cell = cell.strip() if isinstance(cell, str) else repr(cell)
            raise InputFileError(f"{where(i)}, column '{name}': {cell!r} is not a finite number")
    return v


# --------------------------------------------------------------------------- threads
#: Seconds a stopping reader or writer thread is waited for: a block of a regular file (the
#: only input read ahead) is read and parsed, or a chunk formatted, in milliseconds.
_JOIN_S = 2.0


def _put(q: "queue.Queue", item: Any, stop: threading.Event) -> bool:
    """Put ``item`` on the bounded queue ``q`` unless ``stop`` is set first."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.05)
            return True
        except queue.Full:
            continue
    return False


class _Ahead:
    """Items of ``source`` produced by a daemon thread at most ``depth`` ahead of the caller,
    in order; an exception of the thread is raised to the caller at its place in the order
    (the chunks before it are delivered first, as without the thread)."""

    def __init__(self, source: Iterator[Any], depth: int):
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._source = source
        self._thread = threading.Thread(target=self._run, name="deltacomp-read-ahead",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for item in self._source:
                if not _put(self._q, (True, item), self._stop):
                    return
            _put(self._q, (False, None), self._stop)
        except BaseException as exc:  # delivered to the caller, in order
            _put(self._q, (False, exc), self._stop)

    def __iter__(self) -> Iterator[Any]:
        try:
            while True:
                ok, item = self._q.get()
                if ok:
                    yield item
                elif item is None:
                    return
                else:
                    raise item
        finally:
            self._stop.set()  # the thread ends at its next put; ChunkReader.close waits for it

    def stop(self) -> None:
        """Stop the thread (it finishes the block at hand) and wait for it."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(_JOIN_S)


# --------------------------------------------------------------------------- reader
class ChunkReader:
    """An open input file read in chunks; see :func:`read_chunks`."""

    def __init__(self, path: str | Path, float_columns: Sequence[str] = (), *,
                 chunk_rows: int = DEFAULT_CHUNK_ROWS, allow_nan: bool = False, min_rows: int = 1,
                 block_bytes: int = CSV_BLOCK_BYTES, prefetch: int = 0):
        if int(chunk_rows) < 1:
            raise InputFileError(f"chunk_rows: expected a positive number of rows, got {chunk_rows!r}")
        self.prefetch = max(int(prefetch), 0)
        self._ahead: _Ahead | None = None
        self.float_columns = tuple(float_columns)
        self.chunk_rows, self.allow_nan, self.min_rows = int(chunk_rows), allow_nan, min_rows
        self.block_bytes = max(int(block_bytes), READ_BLOCK_BYTES + 1)
        self.parquet = is_parquet(path) and str(path) != "-"
        self._fh = None
        self.rows_read = 0
        if self.parquet:
            self._open_parquet(path)
        else:
            self._open_csv(path)
        if self.prefetch and not self._regular_file():
            # a pipe, FIFO or terminal may stall: read it in the caller's thread, where Ctrl-C
            # and SIGTERM interrupt a blocked read (a reading thread would hold the file, and
            # stdin's lock at the interpreter's exit)
            self.prefetch = 0
        cols = set(self.columns)
        missing = [n for n in self.float_columns if n not in cols]
        if missing:
            self.close()
            raise InputFileError(f"{self.source}: missing column(s) {missing}; the header has "
                                 f"{self.columns}")

    def _regular_file(self) -> bool:
        import os
        import stat

        if self.parquet:
            return True
        try:
            return stat.S_ISREG(os.fstat(self._fh.fileno()).st_mode)
        except (AttributeError, OSError, ValueError):  # a file object without a descriptor
            return False

    # ---- Parquet
    def _open_parquet(self, path: str | Path) -> None:
        import pyarrow.parquet as pq

        self.source = str(Path(path))
        if not Path(path).is_file():
            kind = "is a directory, not a Parquet file" if Path(path).is_dir() else "Parquet file not found"
            raise InputFileError(f"{self.source}: {kind}")
        try:
            self._pq = pq.ParquetFile(path)
        except Exception as exc:  # pyarrow raises several kinds for a bad file
            raise InputFileError(f"{self.source}: not a Parquet file ({str(exc).splitlines()[0]})") from None
        self.columns = list(self._pq.schema_arrow.names)
        check_header(self.source, self.columns, 0)

    # ---- CSV
    def _open_csv(self, path: str | Path) -> None:
        self.source, self._fh = open_input(path)
        self._line = 1  # line number of the first byte of self._pending
        self._pending = b""
        self._carried = 0
        self._eof = False
        self._first = True
        self._rows_parsed = 0
        header = None
        while header is None:
            lines = self._complete_lines()
            if lines is None:
                raise InputFileError(f"{self.source}: empty file (no header row)")
            text = self._decode(lines, self._line)
            for row, k in csv_rows(self.source, text):
                lineno = self._line + k - 1
                check_cells(self.source, row, lineno, None)
                if is_skipped(row):
                    continue
                header = [c.strip() for c in row]
                check_header(self.source, header, lineno)
                # what follows the header line goes back to the pending bytes
                cut = _nth_line_end(lines, k)
                self._pending = lines[cut:] + self._pending
                self._line = lineno + 1
                break
            else:
                self._line += lines.count(b"\n")
        self.columns = header
        self._header_line = self._line - 1

    def _decode(self, data: bytes, first_line: int) -> str:
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as exc:
            line = first_line + data.count(b"\n", 0, exc.start)
            raise InputFileError(f"{self.source}: line {line}: not a UTF-8 text file (binary data?)") from None

    def _complete_lines(self) -> bytes | None:
        """The next run of whole lines (the last one may lack its newline at the end of the
        input), or None at the end."""
        while True:
            if self._eof:
                data, self._pending = self._pending, b""
                return data or None
            block = read_block(self._fh, self.block_bytes)
            if self._first:
                self._first = False
                if block.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte-order mark
                    block = block[3:]
            if not block:
                self._eof = True
                continue
            self._carried = check_block(self.source, block, self._line + self._pending.count(b"\n"),
                                        self._carried)
            cut = block.rfind(b"\n") + 1
            if cut == 0:
                self._pending += block
                continue
            # one copy of the block (a slice and a concatenation were two)
            data = b"".join((self._pending, memoryview(block)[:cut]))
            self._pending = block[cut:]
            return data

    def _parse(self, lines: bytes, first_line: int, a: NDArray[np.uint8],
               nl: NDArray[np.intp]) -> tuple[Any, NDArray[np.int64]]:
        """The rows of whole ``lines`` (their bytes ``a``, the newlines at ``nl``) as an Arrow
        table of strings and their line numbers."""
        names = [f"c{i}" for i in range(len(self.columns))]
        n_lines = nl.size + (0 if lines.endswith(b"\n") else 1)
        after = nl[: n_lines - 1] + 1  # each line's first byte but the first line's
        if not _SUSPECT_BYTE[a[:1]].any() and not _SUSPECT_BYTE[a[after]].any():
            # fast path: no line may be a comment or a blank row
            return self._arrow(lines, first_line + np.arange(n_lines, dtype=np.int64), names)
        starts = np.empty(n_lines, dtype=np.int64)
        starts[0] = 0
        starts[1:] = after
        ends = np.append(nl, len(lines))[:n_lines]  # end of each line's content (its newline)
        first = np.where(ends > starts, a[np.minimum(starts, len(lines) - 1)], 10)
        # lines that may be a comment or a blank row; the rest are data for sure
        suspect = _SUSPECT_BYTE[first]
        keep = np.ones(n_lines, dtype=bool)
        for k in np.flatnonzero(suspect):
            text = self._decode(lines[starts[k]:ends[k]], first_line + int(k))
            for row, _ in csv_rows(self.source, text):
                keep[k] = not is_skipped(row)
                break
            else:
                keep[k] = False
        line_numbers = first_line + np.flatnonzero(keep)
        if keep.all():
            body = lines
        else:
            lengths = np.diff(np.append(starts, len(lines)))
            body = a[np.repeat(keep, lengths)].tobytes()
        return self._arrow(body, line_numbers, names)

    def _arrow(self, body: bytes, line_numbers: NDArray[np.int64], names: list[str]):
        import pyarrow as pa
        import pyarrow.csv as pcsv

        if not body.endswith(b"\n") and body:
            body += b"\n"
        if not line_numbers.size:
            return pa.table({n: pa.array([], pa.string()) for n in names}).rename_columns(self.columns), line_numbers
        try:
            table = pcsv.read_csv(
                io.BytesIO(body),
                read_options=pcsv.ReadOptions(column_names=names, use_threads=False),
                parse_options=pcsv.ParseOptions(newlines_in_values=False, ignore_empty_lines=False),
                convert_options=pcsv.ConvertOptions(
                    column_types={n: pa.string() for n in names},
                    strings_can_be_null=False, quoted_strings_can_be_null=False),
            )
        except pa.ArrowInvalid as exc:
            self._explain(body, line_numbers, exc)
        if table.num_rows != line_numbers.size:  # a quoted cell spanning lines
            self._explain(body, line_numbers, None)
        table = table.rename_columns(self.columns)
        self._check_cell_lengths(table, line_numbers)
        return table, line_numbers

    def _explain(self, body: bytes, line_numbers: NDArray[np.int64], exc: Exception | None):
        """Name the line that Arrow refused (wrong cell count, bad UTF-8, a line break in a
        quoted cell), by reading the lines one by one."""
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError as err:  # name the file's line, not the kept lines' index
            k = body.count(b"\n", 0, err.start)
            raise InputFileError(f"{self.source}: line {int(line_numbers[k])}: not a UTF-8 text "
                                 "file (binary data?)") from None
        for k, line in enumerate(text.split("\n")[: line_numbers.size]):
            lineno = int(line_numbers[k])
            data_row = self._rows_parsed + k + 1
            rows = list(csv_rows(self.source, line))
            if len(rows) != 1 or line.count('"') % 2:
                raise InputFileError(f"{self.source}: line {lineno}: a quoted cell spanning lines "
                                     "(not supported)")
            row = rows[0][0]
            check_cells(self.source, row, lineno, self.columns)
            if len(row) != len(self.columns):
                raise InputFileError(f"{self.source}: data row {data_row} (line {lineno}) has "
                                     f"{len(row)} cells, the header has {len(self.columns)}")
        msg = str(exc).splitlines()[0] if exc is not None else "rows and lines do not match"
        raise InputFileError(f"{self.source}: lines {int(line_numbers[0])}-{int(line_numbers[-1])}: "
                             f"not valid CSV ({msg})")

    def _check_cell_lengths(self, table: Any, line_numbers: NDArray[np.int64]) -> None:
        for name in table.column_names:
            col = table.column(name)
            if _max_bytes(col) <= MAX_CELL_CHARS:  # bytes >= characters: no cell is too long
                continue
            import pyarrow.compute as pc

            n = pc.utf8_length(col)
            m = pc.max(n).as_py()
            if m is not None and m > MAX_CELL_CHARS:
                k = int(np.flatnonzero(np.asarray(n) > MAX_CELL_CHARS)[0])
                raise InputFileError(f"{self.source}: line {int(line_numbers[k])}, column '{name}': "
                                     f"the cell has {n[k].as_py():,} characters, more than the "
                                     f"limit of {MAX_CELL_CHARS:,} characters")

    def _csv_tables(self) -> Iterator[tuple[Any, NDArray[np.int64] | None]]:
        while True:
            lines = self._complete_lines()
            if lines is None:
                return
            first = self._line
            # the newlines, once per block, in NumPy (which releases the GIL), for the line
            # numbers and the comment/blank-line test alike; it replaced lines.count plus a
            # regular expression: the reader alone on 1e6 rows x 6 columns 0.83-0.91 ->
            # 0.78-0.87 s (benchmarks/bench_io.py --cases read, each tree on PYTHONPATH)
            a = np.frombuffer(lines, dtype=np.uint8)
            nl = np.flatnonzero(a == 10)
            self._line += nl.size
            table, line_numbers = self._parse(lines, first, a, nl)
            self._rows_parsed += table.num_rows
            if table.num_rows:
                yield table, line_numbers

    def _parquet_tables(self) -> Iterator[tuple[Any, None]]:
        import pyarrow as pa

        try:
            for batch in self._pq.iter_batches(batch_size=self.chunk_rows):
                yield pa.Table.from_batches([batch]), None
        except (OSError, pa.ArrowException) as exc:
            raise InputFileError(f"{self.source}: cannot read Parquet data ({str(exc).splitlines()[0]})") from None

    # ---- chunks
    def __iter__(self) -> Iterator[Chunk]:
        if not self.prefetch:
            return self._chunks()
        if self._ahead is not None:
            raise RuntimeError("a ChunkReader with prefetch is iterated once")
        self._ahead = _Ahead(self._chunks(), self.prefetch)
        return iter(self._ahead)

    def _chunks(self) -> Iterator[Chunk]:
        import pyarrow as pa

        tables = self._parquet_tables() if self.parquet else self._csv_tables()
        pending: list[tuple[Any, Any]] = []
        n_pending = 0
        for table, line_numbers in tables:
            pending.append((table, line_numbers))
            n_pending += table.num_rows
            while n_pending >= self.chunk_rows:
                t = pa.concat_tables([p[0] for p in pending]) if len(pending) > 1 else pending[0][0]
                ln = None if self.parquet else np.concatenate([p[1] for p in pending])
                yield self._chunk(t.slice(0, self.chunk_rows), None if ln is None else ln[: self.chunk_rows])
                rest = t.slice(self.chunk_rows)
                pending = [(rest, None if ln is None else ln[self.chunk_rows:])] if rest.num_rows else []
                n_pending = rest.num_rows
        if n_pending:
            t = pa.concat_tables([p[0] for p in pending]) if len(pending) > 1 else pending[0][0]
            ln = None if self.parquet else np.concatenate([p[1] for p in pending])
            yield self._chunk(t, ln)
        if self.rows_read < self.min_rows:
            raise InputFileError(f"{self.source}: no data rows (need at least {self.min_rows})")

    def _chunk(self, table: Any, line_numbers: NDArray[np.int64] | None) -> Chunk:
        table = table.combine_chunks()
        rows = np.arange(self.rows_read + 1, self.rows_read + 1 + table.num_rows, dtype=np.int64)

        def where(i: int) -> str:
            s = f"{self.source}: data row {int(rows[i])}"
            return s + (f" (line {int(line_numbers[i])})" if line_numbers is not None else "")

        floats = np.empty((table.num_rows, len(self.float_columns)))
        for k, name in enumerate(self.float_columns):
            floats[:, k] = _floats(self.source, table.column(name).combine_chunks(), name, where,
                                   self.allow_nan)
        self.rows_read += table.num_rows
        return Chunk(self.source, self.float_columns, floats, table, rows,
                     None if line_numbers is None else np.asarray(line_numbers, dtype=np.int64))

    def close(self) -> None:
        if self._ahead is not None:  # the reading thread stops before its file closes
            self._ahead.stop()
        fh, self._fh = self._fh, None
        if fh is not None and fh is not getattr(sys.stdin, "buffer", None):
            fh.close()

    def __enter__(self) -> "ChunkReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _max_bytes(col: Any) -> int:
    """The byte length of the longest cell of an Arrow string column (from its offsets: four
    bytes a cell instead of every character)."""
    longest = 0
    for chunk in (col.chunks if hasattr(col, "chunks") else [col]):
        if len(chunk) == 0:
            continue
        width = np.int64 if str(chunk.type) == "large_string" else np.int32
        offsets = np.frombuffer(chunk.buffers()[1], dtype=width)[chunk.offset: chunk.offset + len(chunk) + 1]
        longest = max(longest, int(np.diff(offsets).max()))
    return longest


def _nth_line_end(data: bytes, k: int) -> int:
    """The offset just after the ``k``-th (1-based) newline of ``data`` (its length if fewer)."""
    pos = -1
    for _ in range(k):
        pos = data.find(b"\n", pos + 1)
        if pos < 0:
            return len(data)
    return pos + 1


def read_chunks(path: str | Path, float_columns: Sequence[str] = (), *,
                chunk_rows: int = DEFAULT_CHUNK_ROWS, allow_nan: bool = False,
                min_rows: int = 1, prefetch: int = 0) -> ChunkReader:
    """Open a CSV (``'-'``: standard input) or ``.parquet`` file to read in chunks.

    Parameters
    ----------
    path : path or '-'
    float_columns : sequence of str
        Columns returned as float64 in each :attr:`Chunk.floats` ``(n, k)``; a missing one is
        refused at once, naming the file and its header.
    chunk_rows : int
        Rows per chunk (the last may have fewer); memory is bounded by it.
    allow_nan : bool
        Accept NaN and infinities in the float columns.
    min_rows : int
        Fewer data rows in the whole file raise :class:`InputFileError` at the end of the
        iteration (a command writing through :class:`ChunkWriter` then writes nothing).
    prefetch : int
        With ``prefetch=k > 0`` a thread reads and parses up to ``k`` chunks ahead while the
        caller works on the current one (Arrow's parsing and conversion release the GIL: the
        second core does them); the chunks, their numbers and every error are the same, in the
        same order. Memory: ``k + 2`` chunks instead of one. The reader is then iterated once,
        and :attr:`ChunkReader.rows_read` runs ahead of the caller until the end. Only a regular
        file (or Parquet) is read ahead; standard input, a pipe or a FIFO is read in the caller's
        thread, where a signal interrupts a read that waits for a stalled writer.

    Returns
    -------
    ChunkReader
        ``columns`` (the header) is known at once; iterate for the :class:`Chunk` objects; use
        it as a context manager to close the file.
    """
    return ChunkReader(path, float_columns, chunk_rows=chunk_rows, allow_nan=allow_nan,
                       min_rows=min_rows, prefetch=prefetch)


# --------------------------------------------------------------------------- writer
_NEEDS_QUOTES = '[,"\r\n]'


def _plain(col: Any) -> bool:
    """Whether no cell of a string column holds a character CSV must quote."""
    buf = col.buffers()[2]
    raw = buf.to_pybytes() if buf is not None else b""  # one copy, then memchr-speed scans
    return not any(ch in raw for ch in (b",", b'"', b"\n", b"\r"))


#: Columns of at least this many floats are formatted by the compiled formatter
#: (:mod:`deltacomp.io._shortest`, the same bytes as Arrow's cast) when numba is loaded already.
#: Measured (2-core Xeon VM, benchmarks/bench_format.py): ~40 against ~100 ns a number, for a
#: load of ~45 ms once numba runs; one CLI chunk (16,384 rows): the point-file commands load
#: numba only from 100,000 rows (cli._common.SMALL_BATCH_ROWS), 3e5+ numbers, where it pays.
FORMAT_KERNEL_MIN = 1 << 14


#: Rows a compiled line write formats at a time (:meth:`ChunkWriter._write_lines`): its buffer
#: is about ``rows * (the row's text + 26 bytes a float)``, ~10 MB for 6 columns.
LINES_ROWS = 1 << 16


#: Bytes handed to the file at a time: the kernel's write of a few MB at once into the page cache
#: took about 10x the system time of the same bytes in smaller pieces, now and then (230 MB to a
#: file on the 2-core Xeon VM, ``python benchmarks/bench_write_size.py --rounds 6``: 3.8 MB
#: writes 0.04-0.53 s of system time, two rounds of six near 0.5 s; 256 KiB writes 0.04-0.05 s;
#: ``compensate`` on 1e6 rows, its 3.7 MB chunks in one write each, had 0.47-0.76 s of system
#: time in 3 of 4 runs of ``/usr/bin/time``, against 0.21-0.28 s before the compiled lines).
WRITE_BYTES = 1 << 18


def _write_pieces(file: Any, data: memoryview) -> None:
    """Write ``data`` to ``file`` in pieces of at most :data:`WRITE_BYTES` (no copies)."""
    for lo in range(0, len(data), WRITE_BYTES):
        file.write(data[lo:lo + WRITE_BYTES])


def _float_values(values: Any) -> bool:
    """Whether a column to write is floating point without missing values (NumPy or Arrow)."""
    import pyarrow as pa

    if isinstance(values, (pa.Array, pa.ChunkedArray)):
        return pa.types.is_floating(values.type) and not values.null_count
    dtype = getattr(values, "dtype", None)  # a NumPy array's (not another library's dtype)
    return (isinstance(values, np.ndarray) and isinstance(dtype, np.dtype) and dtype.kind == "f"
            and values.ndim == 1 and not is_masked_array(values))


def _compiled_formatter(n: int) -> bool:
    """Whether to format ``n`` floats with the compiled formatter: never a reason to import
    numba (a command on the NumPy path keeps its start-up), nor under ``DELTACOMP_NO_NUMBA``."""
    import os

    return (n >= FORMAT_KERNEL_MIN and "numba" in sys.modules
            and os.environ.get("DELTACOMP_NO_NUMBA", "") in ("", "0"))


def _empty_for_null(text: Any) -> Any:
    """Missing values (a Parquet column's nulls) as empty cells: a null joined into a line would
    make the whole line null, and the row would be dropped."""
    if not text.null_count:
        return text
    import pyarrow.compute as pc

    return pc.fill_null(text, "")


def _as_text(values: Any, name: str) -> Any:
    """One output column as an Arrow string array ready for a CSV line (shortest round-trip
    floats, ``true``/``false``, text quoted where CSV needs it)."""
    return _text_and_plain(values, name)[0]


def _arrow_numbers(arr: NDArray) -> Any:
    """A 1-D NumPy array of numbers or booleans as an Arrow array, from its buffer: ``pa.array``
    would import numpy.ma to ask whether it is masked (~10 ms of a small file's command; numba,
    when it runs, imports it anyway)."""
    import pyarrow as pa

    if arr.dtype.kind == "b":
        return pa.Array.from_buffers(pa.bool_(), len(arr),
                                     [None, pa.py_buffer(np.packbits(arr, bitorder="little"))])
    arr = np.ascontiguousarray(arr)
    if arr.dtype.byteorder == ">":
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return pa.Array.from_buffers(pa.from_numpy_dtype(arr.dtype), len(arr),
                                 [None, pa.py_buffer(arr)])


def _arrow_column(arr: NDArray) -> Any:
    """A NumPy column for a Parquet file: numbers and booleans from their buffers (as the CSV
    writer takes them: byte-swapped arrays too), the rest by ``pa.array``."""
    import pyarrow as pa

    if arr.ndim == 1 and arr.dtype.kind in "biuf":
        return _arrow_numbers(arr)
    return pa.array(arr)


def _arrow_text(arr: NDArray) -> Any:
    """A 1-D NumPy text (``U``) array as an Arrow string array, each cell ending at its first NUL
    as Arrow's conversion of the array does. From a list: ``pa.array`` of the array would import
    numpy.ma (see :func:`_arrow_numbers`); the list costs about the same (200,000 'true'/'false'
    labels: 14.3 ms against 15.4 ms, best of 5 ``timeit`` runs of each ``pa.array`` call)."""
    import pyarrow as pa

    cells = arr.tolist()
    values = pa.array(cells, pa.string())
    data = values.buffers()[2]
    if data is not None and len(data) and not np.frombuffer(data, np.uint8).all():
        values = pa.array([c.partition("\0")[0] for c in cells], pa.string())
    return values


def _text_and_plain(values: Any, name: str) -> tuple[Any, bool]:
    """:func:`_as_text` and whether the text certainly has no quoted cell (numbers and
    booleans never need quotes: no second scan of their text)."""
    import pyarrow as pa

    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if not isinstance(values, pa.Array):
        arr = np.asarray(values)
        if arr.ndim != 1:
            raise ValueError(f"column '{name}': expected a 1-D array, got shape {arr.shape}")
        if arr.dtype.kind in "fc":
            if arr.dtype.kind == "c":
                raise ValueError(f"column '{name}': complex values cannot be written")
            values = _arrow_numbers(arr.astype(np.float64, copy=False))
        elif arr.dtype.kind in "iub":
            values = _arrow_numbers(arr)
        elif arr.dtype.kind == "U":
            values = _arrow_text(arr)
        else:  # objects: text as str() gives it
            try:
                values = pa.array(arr, pa.string())
            except (pa.ArrowInvalid, pa.ArrowTypeError):
                values = pa.array(arr.astype(str), pa.string())
    if pa.types.is_floating(values.type):
        # shortest round-trip digits (double-conversion); never needs quotes
        if not pa.types.is_float64(values.type):
            values = arrow_cast(values, pa.float64())
        if _compiled_formatter(len(values)) and not values.null_count:
            from ._shortest import format_shortest

            return format_shortest(values.to_numpy(zero_copy_only=False)), True
        return _empty_for_null(arrow_cast(values, pa.string())), True
    if pa.types.is_integer(values.type) or pa.types.is_boolean(values.type):
        return _empty_for_null(arrow_cast(values, pa.string())), True
    if not pa.types.is_string(values.type):
        values = arrow_cast(values, pa.string())
    values = _empty_for_null(values)
    if _plain(values):
        return values, True
    import pyarrow.compute as pc

    needs = pc.match_substring_regex(values, _NEEDS_QUOTES)
    if pc.any(needs).as_py():
        quoted = pc.binary_join_element_wise(
            "\"", pc.replace_substring(values, "\"", "\"\""), "\"", "")
        values = pc.if_else(needs, quoted, values)
    return values, _plain(values)


class ChunkWriter(CommitOnExit):
    """Write a table in chunks to a CSV (``'-'``: standard output) or ``.parquet`` file, put
    into place only at the end (see the module).

    Parameters
    ----------
    path : path or '-'
    columns : sequence of str
        The output columns, in order; every :meth:`write` gives each of them.
    comment : str, optional
        Lines written first as ``# ...`` (CSV) or kept in the Parquet file's metadata.
    background : bool
        Format and write in a thread while the caller computes the next chunk (Arrow's
        formatting releases the GIL: the second core does it); the bytes are the same.
        :meth:`write` then checks the columns and takes a copy of NumPy inputs at once; Arrow
        arrays are taken as they are (one made from a NumPy array without a copy must not be
        changed through it until :meth:`commit`). An error of the thread (a full disk) is raised
        by the next :meth:`write`, by :meth:`commit`, or, when the ``with`` block raises, in place
        of the block's exception (it concerns an earlier chunk: without the thread it would
        have come first). :attr:`rows_written` counts the rows written so far by the thread.
    """

    def __init__(self, path: str | Path, columns: Sequence[str], *, comment: str | None = None,
                 background: bool = False):
        self.path = path
        self.columns = list(columns)
        if len(set(self.columns)) != len(self.columns):
            raise ValueError(f"duplicate output column names in {self.columns}")
        self.parquet = is_parquet(path) and str(path) != "-"
        self.comment = comment
        self.rows_written = 0
        self._out = AtomicOutput(path)
        self._pq = None
        self._behind: _Behind | None = None
        if not self.parquet:
            import csv

            head = io.StringIO()
            if comment:
                head.write("".join(f"# {line}\n" for line in comment.splitlines()))
            csv.writer(head, lineterminator="\n").writerow(self.columns)
            try:
                self._out.file.write(head.getvalue().encode("utf-8"))
            except OSError as exc:  # a full disk names the output, not its temporary
                self._out.abort()
                raise _named(exc, path) from None
        if background:
            self._behind = _Behind(self._write_checked)

    def write(self, data: Mapping[str, Any]) -> None:
        """Append rows: ``data`` maps every output column to a 1-D array (floats, ints, bools,
        text or Arrow arrays) of one common length. An ``OSError`` (a full disk) names the
        output, not its temporary."""
        missing = [c for c in self.columns if c not in data]
        if missing:
            raise ValueError(f"write: missing column(s) {missing}")
        lengths = {c: len(data[c]) for c in self.columns}
        n = next(iter(lengths.values())) if lengths else 0
        if any(v != n for v in lengths.values()):
            raise ValueError(f"write: columns of different lengths {lengths}")
        if n == 0:
            return
        if self._behind is None:
            self._write_checked(data, n)
            return
        import pyarrow as pa

        # the thread formats later: a copy of what the caller may still change, checked here
        owned = {}
        for c in self.columns:
            v = data[c]
            if not isinstance(v, (pa.Array, pa.ChunkedArray)):
                v = np.array(v)
                if v.ndim != 1:
                    raise ValueError(f"column '{c}': expected a 1-D array, got shape {v.shape}")
                if v.dtype.kind == "c":
                    raise ValueError(f"column '{c}': complex values cannot be written")
            owned[c] = v
        self._behind.put((owned, n))

    def _write_checked(self, data: Mapping[str, Any], n: int) -> None:
        try:
            self._write(data, n)
        except OSError as exc:
            raise _named(exc, self.path) from None

    def _write(self, data: Mapping[str, Any], n: int) -> None:
        import pyarrow as pa

        if self.parquet:
            import pyarrow.parquet as pq

            arrays = [d.combine_chunks() if isinstance(d, pa.ChunkedArray) else
                      (d if isinstance(d, pa.Array) else _arrow_column(np.asarray(d)))
                      for d in (data[c] for c in self.columns)]
            table = pa.table(dict(zip(self.columns, arrays)))
            if self._pq is None:
                meta = {b"deltacomp.comment": self.comment.encode()} if self.comment else None
                schema = table.schema.with_metadata(meta) if meta else table.schema
                self._pq = pq.ParquetWriter(self._out.file, schema)
            self._pq.write_table(table.cast(self._pq.schema))
        elif not self._write_lines(data, n):
            # (pyarrow.compute is imported only where it is needed: ~30 ms of start-up)
            texts = [_text_and_plain(data[c], c) for c in self.columns]
            cols = [t for t, _ in texts]
            plain = all(p for _, p in texts)
            if len(cols) == 1:  # an empty single cell would read back as a blank line
                import pyarrow.compute as pc

                cols[0] = pc.if_else(pc.equal(cols[0], ""), "\"\"", cols[0])
                plain = _plain(cols[0])
            if not plain:
                import pyarrow.compute as pc

                # some cells are quoted: join the final text row by row in Arrow
                line = cols[0] if len(cols) == 1 else pc.binary_join_element_wise(*cols, ",")
                line = pc.binary_join_element_wise(line, "", "\n")  # each row + "\n"
                buf = line.buffers()
                offsets = np.frombuffer(buf[1], dtype=np.int32)[line.offset: line.offset + len(line) + 1]
                _write_pieces(self._out.file, memoryview(buf[2])[int(offsets[0]): int(offsets[-1])])
            else:
                # no cell needs quotes: Arrow's CSV writer joins them (~7x the join above)
                import pyarrow.csv as pcsv

                pcsv.write_csv(pa.table(cols, names=[f"c{i}" for i in range(len(cols))]),
                               self._out.file, write_options=pcsv.WriteOptions(
                                   include_header=False, quoting_style="none"))  # eol: "\n"
        self.rows_written += n

    def _write_lines(self, data: Mapping[str, Any], n: int) -> bool:
        """Write CSV rows with the compiled formatter when it applies (numba loaded, at least
        :data:`FORMAT_KERNEL_MIN` floats, no cell to quote): the float columns formatted straight
        into the lines, the other cells copied in (the bytes of Arrow's writer, without its
        string arrays of the floats and its join). False if it does not apply (nothing written)."""
        import pyarrow as pa

        floats = [c for c in self.columns if _float_values(data[c])]
        if not floats or not _compiled_formatter(n * len(floats)):
            return False
        cols = []
        for c in self.columns:
            v = data[c]
            if c in floats:
                v = np.asarray(v.combine_chunks() if isinstance(v, pa.ChunkedArray) else v)
                if v.dtype != np.float64:
                    v = v.astype(np.float64)
            else:
                v, plain = _text_and_plain(v, c)
                if not plain:
                    return False
            cols.append(v)
        from ._shortest import csv_lines  # (a float's text is never empty: no '""' to write)

        for lo in range(0, n, LINES_ROWS):
            part = [col[lo:lo + LINES_ROWS] for col in cols]
            _write_pieces(self._out.file, memoryview(csv_lines(part)))
        return True

    def commit(self) -> None:
        """Finish the file and put it into place."""
        if self._behind is not None:
            self._behind.finish()  # raises the thread's error, if any
        if self._pq is not None:
            self._pq.close()
        elif self.parquet:  # no rows: still a valid, empty Parquet file with the columns
            import pyarrow as pa
            import pyarrow.parquet as pq

            pq.write_table(pa.table({c: pa.array([], pa.float64()) for c in self.columns}),
                           self._out.file)
        self._out.commit()

    def abort(self) -> None:
        """Leave the target as it was."""
        if self._behind is not None:
            self._behind.stop()
        self._out.abort()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and issubclass(exc_type, Exception) and self._behind is not None:
            # the thread's chunks came before the one that failed: its error (a full disk) would
            # have been raised first without the thread, so it is the one reported
            err = self._behind.drain()
            if err is not None:
                self.abort()
                raise err from exc
        super().__exit__(exc_type, exc, tb)


class _Behind:
    """Calls of ``work(*item)`` for the items put, in order, by a daemon thread: one item at
    work and at most one waiting (more only held memory: ``cli._common.CLI_PREFETCH``); its
    first exception is raised by the next :meth:`put` or by :meth:`finish` (the later items
    are dropped)."""

    def __init__(self, work):
        self._work = work
        self._q: queue.Queue = queue.Queue(maxsize=1)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="deltacomp-write-behind",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._q.get()  # None: the end (finish, drain or stop put it)
            if item is None:
                return
            if self._error is None and not self._stop.is_set():
                try:
                    self._work(*item)
                except BaseException as exc:
                    self._error = exc

    def _raise(self) -> None:
        if self._error is not None:
            exc, self._error = self._error, None
            self._stop.set()
            raise exc

    def put(self, item: Any) -> None:
        self._raise()
        if not _put(self._q, item, self._stop):
            self._raise()

    def finish(self) -> None:
        """Wait for every item to be done; raise the thread's error, if any."""
        if _put(self._q, None, self._stop):
            self._thread.join()
        else:  # stopped after an error: wake and end the thread
            self.stop()
        self._raise()

    def drain(self) -> BaseException | None:
        """Let the thread do the items put so far, then end it; its error, if any."""
        if self._thread.is_alive() and _put(self._q, None, self._stop):
            self._thread.join(_JOIN_S)
        err, self._error = self._error, None
        return err

    def stop(self) -> None:
        """Drop what is left and wait for the item at hand."""
        self._stop.set()
        if self._thread.is_alive():
            try:  # wake the thread if it waits for an item
                while True:
                    self._q.get_nowait()
            except queue.Empty:
                pass
            try:
                self._q.put_nowait(None)
            except queue.Full:
                pass
            self._thread.join(_JOIN_S)



__all__ = ["Chunk", "ChunkReader", "ChunkWriter", "read_chunks", "DEFAULT_CHUNK_ROWS", "is_parquet"]
