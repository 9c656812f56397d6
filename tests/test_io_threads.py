"""The threaded forms of :mod:`deltacomp.io.stream` (issue 14): ``read_chunks(prefetch=k)`` reads
ahead in a thread and ``ChunkWriter(background=True)`` formats and writes behind, as the CLI uses
them. The chunks, their row and line numbers, every error (at its place in the order) and the
bytes written are those of the plain forms; the threads stop when the caller stops."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from deltacomp.exceptions import InputFileError
from deltacomp.io import ChunkWriter, read_chunks

XYZ = ["x_mm", "y_mm", "z_mm"]


def write_points(path, n, bad_row=None, comment_every=0):
    rng = np.random.default_rng(1)
    lines = ["x_mm,y_mm,z_mm,id"]
    for i in range(n):
        if comment_every and i % comment_every == 0:
            lines.append(f"# comment before row {i + 1}")
        x, y, z = (float(v) for v in rng.uniform(-100, 100, 3))
        cell = "oops" if bad_row == i + 1 else repr(y)
        lines.append(f"{x!r},{cell},{z!r},p{i}")
    path.write_text("\n".join(lines) + "\n")


def threads_named(prefix):
    return [t for t in threading.enumerate() if t.name.startswith(prefix) and t.is_alive()]


@pytest.mark.parametrize("chunk_rows, prefetch", [(1, 1), (7, 2), (64, 3), (10_000, 2)])
def test_prefetch_gives_the_same_chunks(tmp_path, chunk_rows, prefetch):
    p = tmp_path / "p.csv"
    write_points(p, 500, comment_every=37)
    with read_chunks(p, XYZ, chunk_rows=chunk_rows) as r:
        plain = list(r)
    with read_chunks(p, XYZ, chunk_rows=chunk_rows, prefetch=prefetch) as r:
        ahead = list(r)
        assert r.rows_read == 500
    assert len(plain) == len(ahead)
    for a, b in zip(plain, ahead):
        assert a.floats.tobytes() == b.floats.tobytes()
        assert (a.rows == b.rows).all() and (a.lines == b.lines).all()
        assert a.text("id") == b.text("id")
    assert not threads_named("deltacomp-read-ahead")


@pytest.mark.parametrize("prefetch", [1, 2, 8])
def test_a_bad_cell_in_a_later_chunk_comes_after_the_good_chunks(tmp_path, prefetch):
    p = tmp_path / "p.csv"
    write_points(p, 300, bad_row=250)
    seen = []
    with read_chunks(p, XYZ, chunk_rows=16, prefetch=prefetch) as r:
        with pytest.raises(InputFileError, match=r"data row 250 \(line 251\), column 'y_mm': 'oops'"):
            for chunk in r:
                seen.append(int(chunk.rows[-1]))
    assert seen == list(range(16, 241, 16))  # every chunk before the bad one, in order
    assert not threads_named("deltacomp-read-ahead")


def test_leaving_early_stops_the_reading_thread(tmp_path):
    p = tmp_path / "p.csv"
    write_points(p, 2000)
    with read_chunks(p, XYZ, chunk_rows=8, prefetch=2) as r:
        for k, _ in enumerate(r):
            if k == 3:
                break
    assert not threads_named("deltacomp-read-ahead")


def test_a_prefetching_reader_is_iterated_once(tmp_path):
    p = tmp_path / "p.csv"
    write_points(p, 10)
    with read_chunks(p, XYZ, prefetch=1) as r:
        list(r)
        with pytest.raises(RuntimeError, match="iterated once"):
            iter(r)


def test_too_few_rows_raised_through_the_thread(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("x_mm,y_mm,z_mm\n# no data\n")
    with read_chunks(p, XYZ, prefetch=2) as r:
        with pytest.raises(InputFileError, match="no data rows"):
            list(r)


def write_all(path, chunks, background, mutate=False):
    with ChunkWriter(path, ["id", "a_mm", "b_deg", "ok"], background=background) as w:
        for ids, a, b, ok in chunks:
            w.write({"id": ids, "a_mm": a, "b_deg": b, "ok": ok})
            if mutate:  # the caller reuses its buffers: what was written must not change
                a[:] = np.nan
                b[:] = -1.0


def some_chunks(k=9, n=1000):
    rng = np.random.default_rng(2)
    out = []
    for j in range(k):
        a = rng.standard_normal(n) * 10.0 ** rng.integers(-8, 12, n)
        out.append((np.array([f"r{j}_{i}" for i in range(n)]), a, rng.uniform(-180, 180, n),
                    np.where(a > 0, "true", "false")))
    return out


@pytest.mark.parametrize("name", ["o.csv", "o.parquet"])
def test_background_writer_writes_the_same_bytes(tmp_path, name):
    plain, behind = tmp_path / "plain", tmp_path / "behind"
    plain.mkdir(), behind.mkdir()
    write_all(plain / name, some_chunks(), background=False)
    write_all(behind / name, some_chunks(), background=True, mutate=True)
    if name.endswith(".csv"):
        assert (plain / name).read_bytes() == (behind / name).read_bytes()
    else:
        import pyarrow.parquet as pq

        assert pq.read_table(plain / name).equals(pq.read_table(behind / name))
    assert not threads_named("deltacomp-write-behind")


def test_an_error_in_the_writing_thread_is_raised_and_nothing_is_written(tmp_path):
    out = tmp_path / "o.csv"
    out.write_text("old")
    chunks = some_chunks(k=4)
    ids, a, b, ok = chunks[2]
    chunks[2] = (ids, a.astype(complex), b, ok)  # the thread refuses complex values
    with pytest.raises(ValueError, match="complex values cannot be written"):
        write_all(out, chunks, background=True)
    assert out.read_text() == "old"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["o.csv"]  # no temporary left
    assert not threads_named("deltacomp-write-behind")


def test_an_exception_of_the_caller_stops_the_writer_and_writes_nothing(tmp_path):
    out = tmp_path / "o.csv"
    with pytest.raises(KeyError):
        with ChunkWriter(out, ["a_mm"], background=True) as w:
            for _ in range(50):
                w.write({"a_mm": np.arange(10_000.0)})
            raise KeyError("the caller fails")
    assert not out.exists() and not list(tmp_path.iterdir())
    assert not threads_named("deltacomp-write-behind")


def test_the_writer_formats_big_float_columns_compiled_with_arrows_bytes(tmp_path, monkeypatch):
    pytest.importorskip("numba")
    import deltacomp.io.stream as stream

    rng = np.random.default_rng(3)
    n = stream.FORMAT_KERNEL_MIN + 5
    bits = rng.integers(0, 2**64, n, dtype=np.uint64).view(np.float64)  # every kind of double
    cols = {"a_mm": bits, "b_deg": rng.uniform(-180, 180, n), "k": np.arange(n)}
    calls = []
    real = stream._compiled_formatter
    monkeypatch.setattr(stream, "_compiled_formatter", lambda m: calls.append(real(m)) or calls[-1])
    with ChunkWriter(tmp_path / "kernel.csv", list(cols)) as w:
        w.write(cols)
    assert calls == [True]  # the float columns formatted by the kernel into the lines
    calls.clear()
    quoted = dict(cols, k=np.array([f"{i},{i}" for i in range(n)]))  # a cell CSV must quote
    with ChunkWriter(tmp_path / "quoted.csv", list(quoted)) as w:
        w.write(quoted)
    assert calls == [True, True, True]  # asked for the lines, then per float column
    monkeypatch.setattr(stream, "_compiled_formatter", lambda m: False)
    with ChunkWriter(tmp_path / "quoted-arrow.csv", list(quoted)) as w:
        w.write(quoted)
    assert (tmp_path / "quoted.csv").read_bytes() == (tmp_path / "quoted-arrow.csv").read_bytes()
    monkeypatch.setattr(stream, "_compiled_formatter", lambda m: False)
    with ChunkWriter(tmp_path / "arrow.csv", list(cols)) as w:
        w.write(cols)
    assert (tmp_path / "kernel.csv").read_bytes() == (tmp_path / "arrow.csv").read_bytes()


class _OtherLibraryColumn:
    """An array-like of another library: a dtype that is not NumPy's, and __array__."""

    class dtype:  # noqa: N801 - no .kind, unlike NumPy's
        pass

    def __init__(self, values):
        self.values = values

    def __len__(self):
        return len(self.values)

    def __array__(self, dtype=None, copy=None):
        return self.values


@pytest.mark.parametrize("background", [False, True])
def test_array_likes_of_other_libraries_are_written_as_their_values(tmp_path, background):
    pytest.importorskip("numba")
    import deltacomp.io.stream as stream

    f = np.random.default_rng(5).uniform(-1, 1, stream.FORMAT_KERNEL_MIN + 3)
    with ChunkWriter(tmp_path / "like.csv", ["a", "b"], background=background) as w:
        w.write({"a": _OtherLibraryColumn(f), "b": f})
    with ChunkWriter(tmp_path / "plain.csv", ["a", "b"], background=background) as w:
        w.write({"a": f, "b": f})
    assert (tmp_path / "like.csv").read_bytes() == (tmp_path / "plain.csv").read_bytes()


def test_a_writer_error_before_the_callers_error_is_the_one_raised(tmp_path, monkeypatch):
    import errno

    from deltacomp.exceptions import DeltaCompError

    out = tmp_path / "o.csv"
    out.write_text("old")
    real = ChunkWriter._write
    calls = []

    def full_disk(self, data, n):
        calls.append(n)
        if len(calls) == 2:  # the second chunk meets a full disk, in the writing thread
            raise OSError(errno.ENOSPC, "No space left on device")
        real(self, data, n)

    monkeypatch.setattr(ChunkWriter, "_write", full_disk)
    with pytest.raises(OSError, match=r"No space left on device: '.*o\.csv'") as info:
        with ChunkWriter(out, ["a_mm"], background=True) as w:
            for _ in range(3):
                w.write({"a_mm": np.arange(100.0)})
            # the caller fails later (e.g. an unreachable row found after the loop)
            raise DeltaCompError("3 of 300 row(s) unreachable")
    assert isinstance(info.value.__cause__, DeltaCompError)  # the caller's, chained
    assert out.read_text() == "old" and sorted(q.name for q in tmp_path.iterdir()) == ["o.csv"]
    assert not threads_named("deltacomp-write-behind")


def test_background_write_checks_the_columns_at_once(tmp_path):
    with pytest.raises(ValueError, match=r"column 'a_mm': expected a 1-D array, got shape \(2, 2\)"):
        with ChunkWriter(tmp_path / "o.csv", ["a_mm"], background=True) as w:
            w.write({"a_mm": np.zeros((2, 2))})
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("background", [False, True])
def test_missing_numbers_beside_quoted_text_keep_their_rows(tmp_path, background):
    import pyarrow as pa

    from deltacomp.io import read_csv

    out = tmp_path / "o.csv"
    with ChunkWriter(out, ["a_mm", "t", "k"], background=background) as w:
        w.write({"a_mm": pa.array([1.0, None, 2.0]), "t": np.array(["x,y", "p", "q"]),
                 "k": pa.array([1, 2, None])})
    t = read_csv(out)
    assert [row[1] for row in t.rows] == ["x,y", "p", "q"]
    assert out.read_text().splitlines()[1:] == ['1,"x,y",1', ",p,2", "2,q,"]


def test_a_stalled_pipe_is_read_in_the_callers_thread_and_sigterm_ends_it(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o.csv"
    out.write_text("old")
    p = subprocess.Popen([sys.executable, "-m", "deltacomp", "ik", "--in", "-", "--out", str(out)],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        p.stdin.write(b"x_mm,y_mm,z_mm\n" + b"0,-500,0\n" * 10)
        p.stdin.flush()  # and the writer stalls: stdin stays open
        time.sleep(2.0)
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        rc = p.wait(timeout=30)
        waited = time.monotonic() - t0
    finally:
        p.kill() if p.poll() is None else None
        p.stdin.close()
    assert rc == 143 and waited < 5.0, (rc, waited)
    assert p.stderr.read().decode().strip().splitlines() == ["deltacomp ik: terminated"]
    assert out.read_text() == "old" and sorted(q.name for q in tmp_path.iterdir()) == ["o.csv"]
