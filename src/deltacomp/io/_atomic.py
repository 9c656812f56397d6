"""Writing outputs so that a failure, Ctrl-C or SIGTERM never leaves a partial or lost file.

The rules, one for files and folders:

* deltacomp replaces outputs it wrote before (any file; a folder carrying its marker
  :data:`MARKER`) without asking, and never replaces a folder it did not make;
* a new or regular file is written to a temporary ``.NAME.pidPID.XXXXXXXX.tmp`` beside it and
  renamed over it (it keeps the mode of the file it replaces; a new file gets ``0666 & ~umask``);
* a symlink is resolved: its target is replaced, the link stays a link;
* what is not a regular file (a FIFO, a pty, ``/dev/null``, ``/dev/stdout``) is written
  *through* (opened and written, never renamed over: a device node stays a device node);
* a regular file with other hard links is written in place (through the existing inode) so
  every link sees the new content; the content is complete (in memory, or in an anonymous
  temporary for a stream) before the target is touched, so a failure while computing leaves the
  old file, and only an I/O error during the final copy itself (a full disk) could leave it
  short. Breaking the links instead (a rename) would silently detach the other names, which is
  the surprise this rule avoids;
* a temporary whose process is dead (killed by SIGKILL, power loss) is removed by the next
  write to the same name; one of a live process (its pid in the name) is never touched.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import signal
import stat
import sys
import tempfile
import threading
from pathlib import Path
from typing import BinaryIO, Iterator, Self

from ..exceptions import DeltaCompError, InputFileError

#: The file that marks a folder deltacomp made (written into every folder :class:`OutputFolder`
#: creates); a folder without it is never replaced.
MARKER = ".deltacomp-output"


class OutputFileError(DeltaCompError):
    """An output cannot be written where asked (closed standard output, a FIFO with no reader,
    a folder deltacomp did not make); the message names the output."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as an exception while :func:`sigterm_as_exception` is in effect. A
    :class:`KeyboardInterrupt`, so every cleanup written for Ctrl-C runs for it too."""


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


# --------------------------------------------------------------------------- signals
def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def sigterm_as_exception() -> Iterator[None]:
    """Within the block (main thread only), SIGTERM raises :class:`Terminated` instead of
    killing the process at once, so temporaries are removed and an old target kept exactly as
    for Ctrl-C. The previous handler is restored after."""
    if not _in_main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)

    def handler(signum, frame):
        raise Terminated("terminated (SIGTERM)")

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


@contextlib.contextmanager
def signals_deferred(done: str | None = None) -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) and SIGTERM back during the renames that put outputs into place, so
    an interrupt cannot leave a folder half-replaced; a signal that came meanwhile is delivered
    right after (``KeyboardInterrupt`` / :class:`Terminated` with the handlers in effect). Only
    the main thread can do this, and only for handlers known to Python; otherwise the block
    runs unprotected.

    ``done``: what is true when the block ended normally (``"out.csv is complete and in
    place"``), added as a note to the interrupt delivered after it, so that the message of a
    command interrupted at its very end says that its output was written."""
    sigs = [signal.SIGINT, signal.SIGTERM]
    previous = {s: signal.getsignal(s) for s in sigs}
    if not _in_main_thread() or any(h is None for h in previous.values()):
        yield
        return
    received: list[int] = []
    for s in sigs:
        signal.signal(s, lambda signum, frame: received.append(signum))
    completed = False
    try:
        yield
        completed = True
    finally:
        for s in sigs:
            signal.signal(s, previous[s])
        try:
            for s in dict.fromkeys(received):
                signal.raise_signal(s)
        except KeyboardInterrupt as exc:  # Terminated is one too
            if completed and done:
                exc.add_note(done)
            raise


# --------------------------------------------------------------------------- temporaries
def temp_prefix(name: str) -> str:
    """The prefix of this process's temporaries for the output ``name``: ``.NAME.pidPID.``."""
    return f".{name}.pid{os.getpid()}."


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True  # another user's process (or a pid we cannot test): keep its files
    return True


def remove_stale_temporaries(directory: Path, name: str) -> list[Path]:
    """Remove the temporaries ``.NAME.pidPID.XXXXXXXX.tmp`` (files or folders) of the output
    ``name`` in ``directory`` whose process ``PID`` is no longer alive; returns what was
    removed. Only deltacomp's own naming is matched, and nothing of a live process. (A pid is
    local to its machine and pid namespace: two hosts writing one network folder could see each
    other's live temporaries as stale.)"""
    pattern = re.compile(rf"\.{re.escape(name)}\.pid([0-9]+)\.[a-z0-9_]{{8}}\.tmp")
    removed = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for e in entries:
        m = pattern.fullmatch(e.name)
        if m is None or _pid_alive(int(m.group(1))):
            continue
        try:
            if e.is_dir(follow_symlinks=False):
                shutil.rmtree(e.path)
            else:
                os.unlink(e.path)
            removed.append(Path(e.path))
        except OSError:
            pass
    return removed


# --------------------------------------------------------------------------- targets
def check_output_file(path: str | Path) -> Path:
    """The folder an output file goes into, after checking that it exists and that ``path`` is
    not itself a folder (:class:`InputFileError` naming the path otherwise). A symlink is
    checked at its target."""
    p = Path(path)
    if p.exists() and _through_proc(p):
        return p.parent  # /dev/stdout and the like: written through
    real = Path(os.path.realpath(p)) if p.is_symlink() else p
    directory = real.parent if str(real.parent) else Path(".")
    if not directory.is_dir():
        raise InputFileError(f"{p}: the output folder {directory} does not exist")
    if real.is_dir():
        raise InputFileError(f"{p}: is a folder; give a file name")
    return directory


def _through_proc(p: Path) -> bool:
    """Whether ``p`` reaches its file through a ``/proc/.../fd`` link (``/dev/stdout``,
    ``/dev/fd/1``): that names an open file of a process, never a place to rename into."""
    q = Path(os.path.abspath(p))
    for _ in range(40):  # the kernel's limit of links followed
        if str(q).startswith("/proc/") or os.path.realpath(q.parent).startswith("/proc/"):
            return True
        if not q.is_symlink():
            return False
        q = Path(os.path.abspath(q.parent / os.readlink(q)))
    return False


def _target(path: str | Path) -> tuple[Path, str, os.stat_result | None]:
    """``(real path, kind, stat)`` of an output: kind ``'new'``, ``'regular'``, ``'linked'``
    (a regular file with other hard links) or ``'through'`` (not a regular file)."""
    p = Path(path)
    check_output_file(p)
    real = Path(os.path.realpath(p)) if p.is_symlink() else p
    try:
        st = os.stat(p)  # follows every link, the kernel's /proc/PID/fd ones too
    except FileNotFoundError:
        return real, "new", None
    if not stat.S_ISREG(st.st_mode) or _through_proc(p):
        # /dev/stdout, /dev/fd/N: an open file of a process, written through its own link
        return p, "through", st
    try:
        st = os.stat(real)
    except FileNotFoundError:
        return real, "new", None
    if not stat.S_ISREG(st.st_mode):
        return real, "through", st
    return real, ("linked" if st.st_nlink > 1 else "regular"), st


def _named(exc: OSError, path: str | Path) -> OSError:
    """``exc`` naming ``path`` (the output the user gave), not a temporary."""
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


def _open_through(real: Path, shown: str | Path) -> BinaryIO:
    """Open a non-regular file for writing without blocking forever on a FIFO with no reader."""
    try:
        # O_APPEND: /dev/stdout redirected to a file (`>> log`) is added to, not overwritten
        fd = os.open(real, os.O_WRONLY | os.O_APPEND | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        if exc.errno == errno.ENXIO:
            raise OutputFileError(f"{shown}: a FIFO (or socket) with no reader; start the program "
                                  "that reads it first") from None
        raise _named(exc, shown) from None
    os.set_blocking(fd, True)
    return os.fdopen(fd, "wb")


def _stdout_buffer() -> BinaryIO:
    out = sys.stdout
    if out is None or getattr(out, "closed", False):
        raise OutputFileError("--out -: standard output is closed")
    return out.buffer if hasattr(out, "buffer") else out  # type: ignore[return-value]


def _write_all(fh: BinaryIO, data: bytes | memoryview) -> None:
    """Write every byte of ``data``: a write to a pipe whose reader has gone can return short
    (the bytes before the reader left) instead of failing; the next write then raises
    ``BrokenPipeError``, so a truncated output never passes for a complete one."""
    mv = memoryview(data).cast("B")
    while mv.nbytes:
        n = fh.write(mv)
        if n is None:  # a non-blocking stream that is full: wait and retry
            import select

            select.select([], [fh], [])
            continue
        mv = mv[n:]


def write_stdout(data: bytes | str) -> None:
    """Write to standard output (UTF-8 bytes, as every file deltacomp writes); a closed
    standard output raises :class:`OutputFileError`, a reader that went away
    ``BrokenPipeError``."""
    try:
        if sys.stdout is None:
            raise OutputFileError("--out -: standard output is closed")
        if isinstance(data, str):
            if not hasattr(sys.stdout, "buffer"):  # a text-only stream (embedding)
                sys.stdout.write(data)
                sys.stdout.flush()
                return
            data = data.encode("utf-8")
        sys.stdout.flush()
        buf = _stdout_buffer()
        _write_all(buf, data)
        buf.flush()
    except OSError as exc:
        if exc.errno == errno.EBADF:
            raise OutputFileError("--out -: standard output is closed") from None
        raise


def _copy_all(src: BinaryIO, dst: BinaryIO) -> None:
    """Copy ``src`` (from where it is) into ``dst`` in blocks, each written completely."""
    while True:
        block = src.read(1 << 20)
        if not block:
            return
        _write_all(dst, block)


def _copy_into(src: BinaryIO, real: Path, shown: str | Path, kind: str) -> None:
    """Copy ``src`` (at its start) into the existing ``real``: through a non-regular file, or
    in place into a hard-linked one (truncated to the new length)."""
    src.seek(0)
    try:
        if kind == "through":
            with _open_through(real, shown) as fh:
                _copy_all(src, fh)
        else:
            with open(real, "r+b") as fh:
                _copy_all(src, fh)
                fh.truncate()
    except OSError as exc:
        raise _named(exc, shown) from None


class CommitOnExit:
    """A ``with`` block for an output: :meth:`commit` when the block ends normally, :meth:`abort`
    when it raises (also when :meth:`commit` itself fails), so nothing partial is left."""

    def commit(self) -> None:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def abort(self) -> None:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def __enter__(self) -> Self:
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


class AtomicOutput(CommitOnExit):
    """A binary file to write an output into, put into place by :meth:`commit` (or at the end of
    a ``with`` block) following the module's rules; :meth:`abort` (or an exception, Ctrl-C or
    SIGTERM in the block) leaves the target as it was and no temporary behind.

    ``'-'`` is standard output: what is written is kept in an anonymous temporary file and copied
    out at the commit, so a failure mid-stream writes nothing there either. The same holds for
    a target written through (a FIFO, a pty) or in place (hard links).

    Attributes
    ----------
    file : binary file
        Where to write.
    """

    def __init__(self, path: str | Path):
        self.shown = path
        self._tmp: Path | None = None
        if str(path) == "-":
            self.real, self.kind, self._st = None, "stdout", None
            _stdout_buffer()  # refuse a closed stdout before anything is computed
        else:
            self.real, self.kind, self._st = _target(path)
        try:
            if self.kind in ("new", "regular"):
                directory = self.real.parent
                remove_stale_temporaries(directory, self.real.name)
                fd, tmp = tempfile.mkstemp(prefix=temp_prefix(self.real.name), suffix=".tmp",
                                           dir=directory)
                self._tmp = Path(tmp)
                self.file: BinaryIO = os.fdopen(fd, "wb")
            else:
                self.file = tempfile.TemporaryFile()  # anonymous: nothing to clean up
        except OSError as exc:
            raise _named(exc, path) from None
        self._done = False

    def commit(self) -> None:
        """Put what was written into place."""
        if self._done:
            return
        try:
            self.file.flush()
            if self.kind == "stdout":
                self.file.seek(0)
                sys.stdout.flush() if sys.stdout is not None else None
                out = _stdout_buffer()
                try:
                    _copy_all(self.file, out)
                    out.flush()
                except OSError as exc:
                    if exc.errno == errno.EBADF:
                        raise OutputFileError("--out -: standard output is closed") from None
                    raise
            elif self.kind in ("through", "linked"):
                _copy_into(self.file, self.real, self.shown, self.kind)
            else:
                mode = stat.S_IMODE(self._st.st_mode) if self._st is not None else 0o666 & ~_umask()
                # mkstemp creates 0600; the replaced file's mode (or a plain open()'s) instead
                os.chmod(self._tmp, mode)
                self.file.close()
                with signals_deferred(f"{self.shown} is complete and in place"):
                    os.replace(self._tmp, self.real)
                self._tmp = None
        except OSError as exc:
            self.abort()
            if isinstance(exc, BrokenPipeError):
                raise
            raise _named(exc, self.shown) from None
        except BaseException:
            self.abort()
            raise
        self._done = True
        self.file.close()

    def abort(self) -> None:
        """Drop what was written; the target stays as it was."""
        self._done = True
        with contextlib.suppress(OSError):
            self.file.close()
        if self._tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(self._tmp)
            self._tmp = None


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (``'-'``: standard output) by the module's rules: a temporary
    ``.NAME.pidPID.XXXXXXXX.tmp`` in the same folder and a rename for a new or regular file (its
    mode kept), through a non-regular file, in place into a hard-linked one, at the target of a
    symlink. A failure never leaves a partial or overwritten file; an ``OSError`` names
    ``path``, not the temporary."""
    if str(path) == "-":
        write_stdout(data)
        return
    real, kind, _ = _target(path)
    if kind in ("through", "linked"):
        # the content is complete in memory: write it straight through (no temporary needed)
        try:
            if kind == "through":
                with _open_through(real, path) as fh:
                    _write_all(fh, data)
            else:
                with open(real, "r+b") as fh:
                    fh.write(data)
                    fh.truncate()
        except OSError as exc:
            if isinstance(exc, BrokenPipeError):
                raise
            raise _named(exc, path) from None
        return
    with AtomicOutput(path) as out:
        try:
            out.file.write(data)
        except OSError as exc:
            raise _named(exc, path) from None


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` (``'-'``: standard output) with
    :func:`atomic_write_bytes`."""
    if str(path) == "-":
        write_stdout(text)
        return
    atomic_write_bytes(path, text.encode("utf-8"))


# --------------------------------------------------------------------------- output folders
def _version() -> str:
    try:
        from importlib.metadata import version

        return version("deltacomp")
    except Exception:  # not installed (a source checkout on PYTHONPATH)
        return "unknown version"


def has_marker(folder: Path) -> bool:
    """Whether ``folder`` carries deltacomp's :data:`MARKER` (a regular file, not a link)."""
    try:
        return stat.S_ISREG(os.lstat(folder / MARKER).st_mode)
    except OSError:
        return False


class OutputFolder(CommitOnExit):
    """Write a folder of outputs atomically: everything goes into a temporary sibling folder
    :attr:`path` (``.NAME.pidPID.XXXXXXXX.tmp``), which :meth:`commit` renames into place; on
    failure (:meth:`abort`, or an exception, Ctrl-C or SIGTERM in a ``with`` block) it is removed
    and nothing partial is left. Ctrl-C and SIGTERM are held back during the renames of
    :meth:`commit`. Every folder it creates carries the marker file :data:`MARKER` (one line
    saying what made it); the folder gets the mode a plain ``mkdir`` gives (``0777 & ~umask``).

    Parameters
    ----------
    target : path
        The output folder. Its parent must exist, and it must not be something else than a
        folder. A symlink to a folder is resolved (the folder it points to is written).
    merge : bool
        False (default): the folder is one result. An existing ``target`` is replaced as a
        whole (moved aside to ``.NAME.pidPID.XXXXXXXX.old``, removed once the new folder is in
        place) only if it is empty or carries the marker (deltacomp made it); any other
        non-empty folder is refused, naming it. True: a new ``target`` is created by one rename;
        into an existing one each written file is moved (replacing a file of that name), other
        files are kept, and the marker is added only to a folder that already had it.
    overwrite : bool
        Accepted for compatibility and without effect: the rule above decides (a folder
        deltacomp made is replaced without asking; one it did not make never is).
    hint : str
        Accepted for compatibility; unused.
    made_by : str
        What the marker says made the folder (e.g. ``'deltacomp tolerance'``).
    """

    def __init__(self, target: str | Path, *, merge: bool = False, overwrite: bool = False,
                 hint: str = "", made_by: str = "deltacomp"):
        t = Path(target)
        if t.is_symlink() and t.is_dir():
            t = Path(os.path.realpath(t))
        self.target = t
        parent = t.parent if str(t.parent) else Path(".")
        if not parent.is_dir():
            raise DeltaCompError(f"{t}: the parent folder {parent} does not exist")
        self.merge, self.overwrite, self.hint, self.made_by = merge, overwrite, hint, made_by
        self._check()
        remove_stale_temporaries(parent, t.name)
        try:
            self.path = Path(tempfile.mkdtemp(prefix=temp_prefix(t.name), suffix=".tmp", dir=parent))
            (self.path / MARKER).write_text(
                f"Written by {made_by} ({_version()}). deltacomp replaces this folder as a whole "
                "when asked to write it again; remove this file to protect the folder.\n",
                encoding="utf-8")
        except OSError as exc:
            if hasattr(self, "path"):
                shutil.rmtree(self.path, ignore_errors=True)
            raise _named(exc, t) from None

    def _check(self) -> None:
        t = self.target
        if t.exists() or t.is_symlink():
            if not t.is_dir():
                raise DeltaCompError(f"{t}: exists and is not a folder")
            if not self.merge and not has_marker(t) and any(t.iterdir()):
                raise DeltaCompError(
                    f"{t}: folder exists, is not empty and was not made by deltacomp (it has no "
                    f"{MARKER} marker); deltacomp never replaces such a folder: choose another "
                    "--out or empty it")

    def commit(self) -> None:
        """Put the written files into place (see the class); the temporary folder is gone after."""
        self._check()
        t, tmp = self.target, self.path
        # mkdtemp creates 0700; give the folder the mode a plain mkdir would (0777 & ~umask)
        os.chmod(tmp, 0o777 & ~_umask())
        old, placed = None, False
        try:
            with signals_deferred(f"{t} is complete and in place"):
                if self.merge and t.exists():
                    if not has_marker(t):  # not ours: do not mark it as replaceable
                        os.unlink(tmp / MARKER)
                    for f in sorted(tmp.iterdir()):
                        os.replace(f, t / f.name)
                    tmp.rmdir()
                    return
                if t.exists():
                    if any(t.iterdir()):
                        old = Path(tempfile.mkdtemp(prefix=temp_prefix(t.name), suffix=".old",
                                                    dir=t.parent))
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
        except OSError as exc:
            raise _named(exc, t) from None
        finally:  # also when a held-back signal is delivered at the end of the block
            if placed and old is not None:
                shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        """Remove the temporary folder and everything written into it."""
        shutil.rmtree(self.path, ignore_errors=True)

    def __exit__(self, exc_type, exc, tb) -> None:
        # an OSError of a file written into the temporary folder (a full disk, say) names the
        # file in the target folder the user gave, not in the temporary one
        inside = (isinstance(exc, OSError) and isinstance(exc.filename, str)
                  and Path(exc.filename).is_relative_to(self.path))
        super().__exit__(exc_type, exc, tb)
        if inside:
            raise _named(exc, self.target / Path(exc.filename).relative_to(self.path)) from None

