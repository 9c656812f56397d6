"""Writing hardening of :mod:`deltacomp.io` (issue 15): device nodes written through, symlinks
and hard links, modes, SIGTERM, stale temporaries, output folders deltacomp did not make,
closed and broken standard output, full disks and read-only folders naming the target."""

from __future__ import annotations

import errno
import os
import signal
import stat
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import deltacomp as dc
from deltacomp.cli import main
from deltacomp.io import (
    MARKER,
    AtomicOutput,
    OutputFileError,
    OutputFolder,
    atomic_write_bytes,
    remove_stale_temporaries,
    write_csv,
)

POINTS = "x_mm,y_mm,z_mm\n0,-560,0\n10,-550,5\n"


def run(*args) -> int:
    return main([str(a) for a in args])


def points(tmp_path) -> Path:
    p = tmp_path / "p.csv"
    p.write_text(POINTS)
    return p


def dead_pid() -> int:
    """The pid of a process that has exited (reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# --------------------------------------------------------------------------- not regular files
def test_fifo_output_is_written_through(tmp_path):
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(open(fifo, "rb").read()))
    reader.start()
    try:
        deadline = time.monotonic() + 20
        while True:  # until the reader thread has the FIFO open
            try:
                atomic_write_bytes(fifo, b"hello\n" * 50_000)  # more than a pipe buffer
                break
            except OutputFileError:
                assert time.monotonic() < deadline
                time.sleep(0.02)
    finally:
        reader.join(timeout=20)
    assert got == [b"hello\n" * 50_000]
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and names(tmp_path) == ["out.fifo"]


def test_cli_out_fifo_is_written_through(tmp_path):
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    inp = points(tmp_path)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(open(fifo, "rb").read()))
    reader.start()
    time.sleep(0.2)
    try:
        assert run("ik", "--in", inp, "--out", fifo) == 0
    finally:
        reader.join(timeout=20)
    assert got[0].decode().splitlines()[0] == "x_mm,y_mm,z_mm,theta1_deg,theta2_deg,theta3_deg"
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and names(tmp_path) == ["out.fifo", "p.csv"]


def test_fifo_with_no_reader_is_refused_at_once(tmp_path, capsys):
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    t0 = time.monotonic()
    assert run("ik", "--in", points(tmp_path), "--out", fifo) == 1
    assert time.monotonic() - t0 < 10
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"deltacomp ik: error: {fifo}: a FIFO (or socket) with no "
                                        "reader; start the program that reads it first"]
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and names(tmp_path) == ["out.fifo", "p.csv"]


def test_pty_output_is_written_through(tmp_path):
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)
        write_csv(path, ["a_mm"], [[1.5], [2.0]])
        assert stat.S_ISCHR(os.stat(path).st_mode)  # still the device, not a file
        os.set_blocking(master, False)
        data = b""
        deadline = time.monotonic() + 10
        while b"2.0" not in data and time.monotonic() < deadline:
            try:
                data += os.read(master, 4096)
            except BlockingIOError:
                time.sleep(0.01)
        assert data.replace(b"\r\n", b"\n") == b"a_mm\n1.5\n2.0\n"
        # a stream too (spooled, then copied through at the end)
        with AtomicOutput(path) as out:
            out.file.write(b"z\n")
        time.sleep(0.05)
        assert os.read(master, 4096).replace(b"\r\n", b"\n") == b"z\n"
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.skipif(not os.path.exists("/dev/stdout"), reason="no /dev/stdout")
def test_dev_stdout_is_written_through(tmp_path):
    inp = points(tmp_path)
    cmd = [sys.executable, "-m", "deltacomp", "ik", "--in", str(inp), "--out", "/dev/stdout"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.splitlines()[0].startswith("x_mm,y_mm,z_mm,theta1_deg")
    log = tmp_path / "log.txt"
    log.write_text("first line\n")
    with open(log, "a") as fh:  # `>> log.txt`: appended to, not overwritten
        assert subprocess.run(cmd, stdout=fh, timeout=60).returncode == 0
    lines = log.read_text().splitlines()
    assert lines[0] == "first line" and lines[1].startswith("x_mm") and len(lines) == 4
    assert names(tmp_path) == ["log.txt", "p.csv"]


# --------------------------------------------------------------------------- links and modes
def test_symlink_target_is_replaced_and_the_link_stays(tmp_path):
    real = tmp_path / "data" / "real.csv"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "link.csv"
    link.symlink_to(real)
    assert run("ik", "--in", points(tmp_path), "--out", link) == 0
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert real.read_text().startswith("x_mm,y_mm,z_mm,theta1_deg")
    assert names(tmp_path) == ["data", "link.csv", "p.csv"] and names(real.parent) == ["real.csv"]
    dangling = tmp_path / "dangling.csv"
    dangling.symlink_to(tmp_path / "data" / "new.csv")
    atomic_write_bytes(dangling, b"new\n")
    assert dangling.is_symlink() and (tmp_path / "data" / "new.csv").read_bytes() == b"new\n"


def test_mode_of_a_replaced_file_is_kept(tmp_path):
    out = tmp_path / "o.csv"
    out.write_text("old")
    os.chmod(out, 0o600)
    assert run("ik", "--in", points(tmp_path), "--out", out) == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o600 and out.read_text().startswith("x_mm")
    os.chmod(out, 0o640)
    with AtomicOutput(out) as f:
        f.file.write(b"streamed\n")
    assert stat.S_IMODE(out.stat().st_mode) == 0o640 and out.read_bytes() == b"streamed\n"
    new = tmp_path / "n.csv"
    atomic_write_bytes(new, b"x")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(new.stat().st_mode) == 0o666 & ~umask


def test_hard_links_are_kept(tmp_path):
    """Chosen: a file with other hard links is written in place, so every name sees the new
    content; the new content is complete before the target is touched."""
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("old content that is longer than the new one\n")
    os.link(a, b)
    assert run("ik", "--in", points(tmp_path), "--out", a) == 0
    assert a.stat().st_nlink == 2 and os.path.samefile(a, b)
    assert b.read_text() == a.read_text() and b.read_text().startswith("x_mm,y_mm,z_mm,theta1_deg")
    with AtomicOutput(b) as out:
        out.file.write(b"short\n")
    assert a.read_bytes() == b"short\n" and a.stat().st_nlink == 2
    # a failure while streaming leaves the linked file as it was
    with pytest.raises(RuntimeError):
        with AtomicOutput(a) as out:
            out.file.write(b"partial")
            raise RuntimeError("boom")
    assert b.read_bytes() == b"short\n" and names(tmp_path) == ["a.csv", "b.csv", "p.csv"]


# --------------------------------------------------------------------------- signals, temporaries
SLOW_WRITER = """
import sys, time
import deltacomp.cli.kin as kin
from deltacomp.cli import main

class Slow(kin.ChunkWriter):  # a write that stops half way (ik streams through ChunkWriter)
    def write(self, data):
        self._out.file.write(b"partial"); self._out.file.flush()
        print("WRITING", flush=True)
        time.sleep(60)

kin.ChunkWriter = Slow
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig, rc, word", [(signal.SIGTERM, 143, "terminated"),
                                           (signal.SIGINT, 130, "interrupted")])
def test_signal_during_a_write_keeps_the_old_target(tmp_path, sig, rc, word):
    out = tmp_path / "o.csv"
    out.write_text("old")
    inp = points(tmp_path)
    p = subprocess.Popen([sys.executable, "-c", SLOW_WRITER, "ik", "--in", str(inp), "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline() == "WRITING\n"
        assert any(n.startswith(".o.csv.pid") for n in names(tmp_path))  # the temporary exists
        p.send_signal(sig)
        assert p.wait(timeout=30) == rc
    finally:
        p.kill() if p.poll() is None else None
    err = p.stderr.read()
    assert err.strip().splitlines() == [f"deltacomp ik: {word}"]
    assert out.read_text() == "old" and names(tmp_path) == ["o.csv", "p.csv"]


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    dead, live = dead_pid(), os.getpid()
    stale = tmp_path / f".o.csv.pid{dead}.abcd_123.tmp"
    mine = tmp_path / f".o.csv.pid{live}.abcd_123.tmp"
    other = tmp_path / ".o.csv.abcd_123.tmp"  # not our naming (no pid): never touched
    other_name = tmp_path / f".x.csv.pid{dead}.abcd_123.tmp"  # another output's: left for it
    stale_dir = tmp_path / f".o.csv.pid{dead}.zzzzzzzz.tmp"
    for f in (stale, mine, other, other_name):
        f.write_text("t")
    stale_dir.mkdir()
    (stale_dir / "f").write_text("t")
    atomic_write_bytes(tmp_path / "o.csv", b"x")
    assert names(tmp_path) == sorted([mine.name, other.name, other_name.name, "o.csv"])
    # the folder writer cleans its own name too
    folder_tmp = tmp_path / f".res.pid{dead}.q1w2e3r4.tmp"
    folder_tmp.mkdir()
    (folder_tmp / MARKER).write_text("x")
    with OutputFolder(tmp_path / "res") as f:
        (f.path / "a.txt").write_text("1")
    assert not folder_tmp.exists() and (tmp_path / "res" / "a.txt").exists()
    assert remove_stale_temporaries(tmp_path, "o.csv") == []


def test_temporary_names_carry_the_pid(tmp_path):
    with AtomicOutput(tmp_path / "o.csv") as out:
        (tmp,) = [n for n in names(tmp_path)]
        assert tmp.startswith(f".o.csv.pid{os.getpid()}.") and tmp.endswith(".tmp")
        out.file.write(b"1")
    assert names(tmp_path) == ["o.csv"]


# --------------------------------------------------------------------------- output folders
def test_tolerance_overwrite_never_replaces_a_folder_it_did_not_make(tmp_path, capsys):
    from test_cli_tolerance import TOL

    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("years of work")
    args = ["tolerance", "--tolerances", TOL, "--samples", "50", "--trajectory", "paper",
            "--no-figures", "--quiet", "--out", precious]
    assert run(*args, "--overwrite") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{precious}: folder exists, is not empty and was not made by deltacomp" in err[0]
    assert names(precious) == ["thesis.tex"] and names(tmp_path) == ["precious"]
    made = tmp_path / "made"
    assert run(*args[:-1], made) == 0 and (made / MARKER).is_file()
    assert run(*args[:-1], made) == 0  # made by deltacomp: replaced without --overwrite
    assert names(tmp_path) == ["made", "precious"]


def test_merge_into_a_foreign_folder_does_not_mark_it(tmp_path):
    t = tmp_path / "o"
    t.mkdir()
    (t / "notes.txt").write_text("mine")
    with OutputFolder(t, merge=True) as out:
        (out.path / "a.txt").write_text("new")
    assert names(t) == ["a.txt", "notes.txt"]  # no marker: a later replace would be refused
    with pytest.raises(dc.DeltaCompError, match="not made by deltacomp"):
        OutputFolder(t)
    new = tmp_path / "n"
    with OutputFolder(new, merge=True) as out:
        (out.path / "a.txt").write_text("new")
    assert names(new) == [MARKER, "a.txt"]


def test_output_folder_through_a_symlink(tmp_path):
    real = tmp_path / "real"
    with OutputFolder(real) as out:
        (out.path / "a.txt").write_text("1")
    link = tmp_path / "link"
    link.symlink_to(real)
    with OutputFolder(link) as out:
        (out.path / "b.txt").write_text("2")
    assert link.is_symlink() and names(real) == [MARKER, "b.txt"]
    assert names(tmp_path) == ["link", "real"]


# --------------------------------------------------------------------------- standard output
def test_closed_stdout_is_a_clean_error(tmp_path):
    inp = points(tmp_path)
    r = subprocess.run(["sh", "-c", f'exec "{sys.executable}" -m deltacomp ik --in "{inp}" --out - >&-'],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == ["deltacomp ik: error: --out -: standard output is closed"]


def test_reader_closing_the_pipe_early_is_not_success(tmp_path):
    inp = tmp_path / "many.csv"
    inp.write_text("x_mm,y_mm,z_mm\n" + "0,-560,0\n" * 20_000)  # ~1.4 MB of output
    p = subprocess.Popen([sys.executable, "-m", "deltacomp", "ik", "--in", str(inp), "--out", "-"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert len(p.stdout.read(100)) == 100
    p.stdout.close()
    assert p.wait(timeout=60) == 141
    assert b"Traceback" not in p.stderr.read()


# --------------------------------------------------------------------------- disk faults
class _FullDisk:
    """A file whose writes fail as on a full disk."""

    def __init__(self, fh):
        self._fh = fh

    def write(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *a):
        self._fh.close()


def test_full_disk_names_the_target(tmp_path, capsys, monkeypatch):
    out = tmp_path / "o.csv"
    out.write_text("old")
    inp = points(tmp_path)
    real_fdopen = os.fdopen
    monkeypatch.setattr(os, "fdopen", lambda *a, **k: _FullDisk(real_fdopen(*a, **k)))
    assert run("ik", "--in", inp, "--out", out) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"deltacomp ik: error: {out}: No space left on device"]
    assert out.read_text() == "old" and names(tmp_path) == ["o.csv", "p.csv"]


def test_read_only_folder_names_the_target(tmp_path, capsys, monkeypatch):
    out = tmp_path / "o.csv"
    inp = points(tmp_path)

    def refuse(*a, dir=None, **k):  # as mkstemp fails in a read-only folder, naming its temporary
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.path.join(dir, ".o.csv.x.tmp"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    assert run("ik", "--in", inp, "--out", out) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"deltacomp ik: error: {out}: Permission denied"] and ".tmp" not in err[0]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_for_real(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    try:
        assert run("ik", "--in", points(tmp_path), "--out", ro / "o.csv") == 1
        err = capsys.readouterr().err
        assert f"{ro / 'o.csv'}: Permission denied" in err and ".tmp" not in err
    finally:
        os.chmod(ro, 0o755)


def test_a_disk_fault_inside_an_output_folder_names_the_target(tmp_path):
    """An OSError of a file written into OutputFolder's temporary folder (a full disk) names that
    file in the target folder, and nothing is left."""
    import errno

    target = tmp_path / "mc"
    with pytest.raises(OSError) as info:
        with OutputFolder(target) as folder:
            (folder.path / "a.csv").write_text("partial")
            raise OSError(errno.ENOSPC, "No space left on device", str(folder.path / "a.csv"))
    assert info.value.filename == str(target / "a.csv") and info.value.errno == errno.ENOSPC
    assert names(tmp_path) == []


@pytest.mark.parametrize("values", [
    np.array([True, False, True] * 7),  # 21 bits: a partial last byte
    np.arange(-3, 4, dtype=np.int8),
    np.array([1, 2**40, -5], dtype=">i8"),  # byte-swapped (pa.array refuses these)
    np.arange(9, dtype=np.uint16)[::2],  # strided
    np.array([1.5, -2.0, np.inf, np.nan], dtype=np.float32),
    np.array([], dtype=bool),
    np.where(np.array([True, False]), "true", "false"),
])
def test_number_and_text_columns_are_written_as_arrow_would(tmp_path, values):
    """NumPy columns go to Arrow from their buffers (or a list, for text) instead of pa.array,
    which would import numpy.ma: the same cells as Arrow's own conversion."""
    import pyarrow as pa
    import pyarrow.compute as pc

    from deltacomp.io.stream import _as_text

    native = values.astype(values.dtype.newbyteorder("=")) if values.dtype.kind in "iuf" else values
    if native.dtype.kind == "f":
        native = native.astype(np.float64)
    ref = pc.cast(pa.array(native), pa.string()) if native.dtype.kind != "U" else pa.array(native)
    assert _as_text(values, "v").equals(ref)


def test_text_cells_end_at_their_first_nul_whatever_is_imported(tmp_path):
    """Arrow's conversion of a NumPy text array ends each cell at its first NUL; the writer's own
    conversion (a list, so as not to import numpy.ma) does the same, in a process that has not
    imported numpy.ma and in one that has."""
    code = (
        "import sys, numpy as np\n"
        "from deltacomp.io.stream import ChunkWriter\n"
        "assert 'numpy.ma' not in sys.modules\n"
        "v = np.array(['a\\x00b', 'c', '\\x00x', 'plain'])\n"
        f"with ChunkWriter({str(tmp_path / 'before.csv')!r}, ['a']) as w: w.write({{'a': v}})\n"
        "import numpy.ma\n"
        f"with ChunkWriter({str(tmp_path / 'after.csv')!r}, ['a']) as w: w.write({{'a': v}})\n")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert (tmp_path / "before.csv").read_bytes() == b'a\na\nc\n""\nplain\n'
    assert (tmp_path / "after.csv").read_bytes() == (tmp_path / "before.csv").read_bytes()


def test_parquet_takes_byte_swapped_numbers_as_csv_does(tmp_path):
    import pyarrow.parquet as pq

    from deltacomp.io import ChunkWriter

    cols = {"i": np.array([1, -2, 2**40], dtype=">i8"), "f": np.array([1.5, -0.0, 1e300], dtype=">f8"),
            "b": np.array([True, False, True])}
    with ChunkWriter(tmp_path / "o.parquet", list(cols)) as w:
        w.write(cols)
    table = pq.read_table(tmp_path / "o.parquet")
    for name, v in cols.items():
        assert table.column(name).to_pylist() == v.tolist()
