"""The console script's exit (``deltacomp.cli.run``, also ``python -m deltacomp``): ``main``, then
threading's and ``atexit``'s shutdown, the flush of stdout/stderr, and ``os._exit`` without the
interpreter's teardown. Nothing a command writes or registers may be lost by skipping it."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

# rows above the CLI's NumPy threshold (cli._common.SMALL_BATCH_ROWS): the numba kernels are
# loaded, as in a big run
N_ROWS = 120_000


@pytest.fixture(scope="module")
def points(tmp_path_factory):
    rng = np.random.default_rng(7)
    p = rng.uniform([-50.0, -540.0, -50.0], [50.0, -480.0, 50.0], size=(N_ROWS, 3))
    path = tmp_path_factory.mktemp("exit") / "p.csv"
    path.write_text("x_mm,y_mm,z_mm\n" + "".join(f"{x!r},{y!r},{z!r}\n" for x, y, z in p.tolist()))
    return path


def deltacomp(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "deltacomp", *map(str, args)], env=env,
                          capture_output=True, **kw)


def test_a_large_output_to_stdout_is_complete(points, tmp_path):
    to_file = tmp_path / "a.csv"
    assert deltacomp("ik", "--in", points, "--out", to_file).returncode == 0
    r = deltacomp("ik", "--in", points, "--out", "-")
    assert r.returncode == 0, r.stderr
    assert len(r.stdout) > 10_000_000  # more than any pipe buffer: written out before the exit
    assert r.stdout == to_file.read_bytes()


def test_stderr_redirected_to_a_file_keeps_its_lines(points, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("x_mm,y_mm,z_mm\n0,-500,0\n0,oops,0\n")
    with open(tmp_path / "err.txt", "wb") as err:
        rc = subprocess.run([sys.executable, "-m", "deltacomp", "ik", "--in", str(bad), "--out",
                             str(tmp_path / "o.csv")], stderr=err).returncode
    assert rc == 1
    text = (tmp_path / "err.txt").read_text()
    assert text.startswith("deltacomp ik: error: ") and "data row 2 (line 3), column 'y_mm'" in text
    assert not (tmp_path / "o.csv").exists()


def test_usage_errors_still_exit_2(points):
    r = deltacomp("ik", "--in", points)
    assert r.returncode == 2 and b"--out" in r.stderr


def test_atexit_handlers_and_non_daemon_threads_still_run(points, tmp_path):
    # a plugin module (loaded by deltacomp at import, DELTACOMP_PLUGINS) that leaves work for
    # the interpreter's shutdown: an atexit handler and a non-daemon thread still running
    marker_atexit, marker_thread = tmp_path / "atexit.txt", tmp_path / "thread.txt"
    (tmp_path / "exit_plugin.py").write_text(textwrap.dedent(f"""
        import atexit, threading, time
        atexit.register(lambda: open({str(marker_atexit)!r}, "w").write("ran"))
        def late():
            time.sleep(0.5)
            open({str(marker_thread)!r}, "w").write("joined")
        threading.Thread(target=late, daemon=False).start()
        """))
    env = dict(os.environ, DELTACOMP_PLUGINS="exit_plugin",
               PYTHONPATH=os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    r = deltacomp("ik", "--in", points, "--out", tmp_path / "o.csv", env=env)
    assert r.returncode == 0, r.stderr
    assert marker_atexit.read_text() == "ran"
    assert marker_thread.read_text() == "joined"


def test_the_console_script_is_run():
    # what `pip install` writes for the `deltacomp` command
    from importlib.metadata import entry_points

    (ep,) = [e for e in entry_points(group="console_scripts") if e.name == "deltacomp"]
    assert ep.value == "deltacomp.cli:run"


def test_a_profiler_still_writes_its_profile(points, tmp_path):
    prof = tmp_path / "ik.prof"
    r = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "deltacomp", "ik",
                        "--in", str(points), "--out", str(tmp_path / "o.csv")], capture_output=True)
    assert r.returncode == 0, r.stderr
    assert prof.stat().st_size > 0  # the usual exit: cProfile writes after the module returns


def test_run_by_another_program_returns_to_it(points, tmp_path):
    code = textwrap.dedent(f"""
        import runpy, sys
        sys.argv = ["deltacomp", "ik", "--in", {str(points)!r}, "--out", {str(tmp_path / "o.csv")!r}]
        try:
            runpy.run_module("deltacomp", run_name="__main__")
        except SystemExit as exc:
            print("returned", exc.code)
        """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "returned 0", r


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_failed_final_flush_of_stdout_is_named(points):
    # the sources table goes to stdout; block buffered (no PYTHONUNBUFFERED) it is written at
    # the final flush, which fails on a full device
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    with open("/dev/full", "wb") as full:
        r = subprocess.run([sys.executable, "-m", "deltacomp", "sources", "--model", "linear",
                            "--in", str(points)], stdout=full, stderr=subprocess.PIPE, env=env)
    assert r.returncode == 120
    assert r.stderr.decode().strip().splitlines() == [
        "deltacomp sources: error: standard output: No space left on device"]


def test_a_closed_pipe_at_the_final_flush_exits_141(points):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    p = subprocess.Popen([sys.executable, "-m", "deltacomp", "sources", "--model", "linear", "--in",
                          str(points)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    p.stdout.close()  # the reader is gone before anything is written
    _, err = p.communicate(timeout=120)
    assert p.returncode == 141 and err == b""


def test_a_wrapper_around_run_keeps_its_finally(points, tmp_path):
    code = "from deltacomp.cli import run\ntry:\n    run()\nfinally:\n    print('finally ran')\n"
    r = subprocess.run([sys.executable, "-c", code, "ik", "--in", str(points), "--out",
                        str(tmp_path / "o.csv")], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "finally ran", r


def test_runpy_with_alter_sys_returns_to_the_caller(points, tmp_path):
    code = textwrap.dedent(f"""
        import runpy, sys
        sys.argv = ["deltacomp", "ik", "--in", {str(points)!r}, "--out", {str(tmp_path / "o.csv")!r}]
        try:
            runpy.run_module("deltacomp", run_name="__main__", alter_sys=True)
        except SystemExit as exc:
            print("returned", exc.code)
        """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "returned 0", r


def test_the_debugger_sees_the_program_exit(points, tmp_path):
    r = subprocess.run([sys.executable, "-m", "pdb", "-m", "deltacomp", "ik", "--in", str(points),
                        "--out", str(tmp_path / "o.csv")], input="c\nq\n", capture_output=True,
                       text=True, timeout=300)
    assert "The program exited via sys.exit(). Exit status: 0" in r.stdout, r.stdout[-2000:]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_full_stdout_is_named_once(points):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    with open("/dev/full", "wb") as full:
        r = subprocess.run([sys.executable, "-m", "deltacomp", "ik", "--in", str(points), "--out",
                            "-"], stdout=full, stderr=subprocess.PIPE, env=env)
    assert r.returncode == 1
    assert r.stderr.decode().strip().splitlines() == ["deltacomp ik: error: -: No space left on device"]
