#!/usr/bin/env python
"""End-to-end benchmark of the point-file commands (run by hand; never part of the test suite).

    python benchmarks/bench_cli.py                         # 1e6 and 5e6 rows, in a temp folder
    python benchmarks/bench_cli.py --rows 1e6 --commands ik,compensate --json cli.json
    python benchmarks/bench_cli.py --profile compensate    # also cProfile one 1e6-row run
    python benchmarks/bench_cli.py --rows 1e6 --commands ik,compensate --compare /tmp/before/src \
        --repeat 5                                         # interleaved A/B against another tree
    python benchmarks/bench_cli.py --rows 1e6 --phases     # where ik's time goes, in-process

Writes reachable point files (x_mm,y_mm,z_mm, full-precision random points inside the paper
robot's workspace, reachable by both ``paper`` and ``paper-table2``) of each ``--rows``, then runs
each command end to end as a subprocess under ``/usr/bin/time -v`` (wall, peak RSS):

ik          ``deltacomp ik --in P --out A``
fk          ``deltacomp fk --in A --out B`` (A: the angles ik wrote)
errors      ``deltacomp errors --model exact --in P --out E``
compensate  ``deltacomp compensate --predictor exact --in P --out C``

and, in the same run, ``cat P > /dev/null`` (the floor: reading the bytes) and ``cat P > copy``
(reading and writing them). The numba cache is
warmed first (one run of each command on 200,000 rows, above the CLI's NumPy threshold).
Each output replaces the previous run's (as a user re-running a command; ``--fresh-out``
removes it first, a new file). Reported: wall s, rows/s, peak RSS MB, the ratio of each wall time to cat's, the machine and
the load average (``os.getloadavg``).

``--compare SRC`` runs every command ``--repeat`` times alternating between the package under
``SRC`` (``PYTHONPATH=SRC``, e.g. a copy of ``src/`` before a change) and this checkout's, and
reports each side's best and median wall time and CPU time (user + system, all threads: steadier
than the wall time when other jobs take the cores) and their ratio (before / after: > 1 means this
tree is faster), with the load average before and after (the machine is shared: only the ratios
of interleaved runs mean much). ``--phases`` times ``ik``'s steps in one process (start-up
imports, the first kernel call, reading, the kernel, the singular-pose check, formatting and
writing) on the first ``--rows``, one after the other (no reading or writing thread, unlike
the command: the steps' own costs, whose sum exceeds the command's wall time).
Goals (issue #14): ik >= 1e6 rows/s and compensate >= 3e5 rows/s on 1e6 rows; peak RSS <= 300
MB on 5e6 rows for ik, errors and compensate.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

COMMANDS = {
    "ik": ["ik", "--in", "{P}", "--out", "{D}/ik.csv"],
    "fk": ["fk", "--in", "{A}", "--out", "{D}/fk.csv"],
    "errors": ["errors", "--model", "exact", "--in", "{P}", "--out", "{D}/errors.csv"],
    "compensate": ["compensate", "--predictor", "exact", "--in", "{P}", "--out", "{D}/comp.csv"],
}
GOALS = {("ik", "rows_per_s"): 1e6, ("compensate", "rows_per_s"): 3e5}
RSS_GOAL_MB = 300


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def make_points(path: Path, rows: int, seed: int = 0) -> None:
    """``rows`` random points (full precision) in a box well inside the workspace."""
    import deltacomp as dc
    from deltacomp.io import ChunkWriter

    rng = np.random.default_rng(seed)
    robots = (dc.DeltaRobot.paper(), dc.DeltaRobot.paper_table2())
    with ChunkWriter(path, ["x_mm", "y_mm", "z_mm"]) as w:
        done = 0
        while done < rows:
            n = min(1 << 18, rows - done)
            p = rng.uniform([-60.0, -560.0, -60.0], [60.0, -480.0, 60.0], size=(2 * n, 3))
            ok = np.ones(len(p), dtype=bool)
            for r in robots:
                ok &= r.solve_inverse(p).reachable
            p = p[ok][:n]
            w.write({"x_mm": p[:, 0], "y_mm": p[:, 1], "z_mm": p[:, 2]})
            done += len(p)


#: This checkout's package: every command runs it (``PYTHONPATH``), not an installed copy.
SRC = str(Path(__file__).resolve().parents[1] / "src")


#: ``--fresh-out``: each command's output is removed before it runs (a new file) instead of
#: being replaced (the default, as a user re-running a command does)
FRESH_OUT = [False]


def timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """``(wall s, peak RSS MB)`` of ``cmd`` under /usr/bin/time -v."""
    env = env or dict(os.environ, PYTHONPATH=SRC)
    if FRESH_OUT[0] and "--out" in cmd:
        Path(cmd[cmd.index("--out") + 1]).unlink(missing_ok=True)
    t0 = time.perf_counter()
    r = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True, env=env)
    # wall by the clock around it: /usr/bin/time's own field has 10 ms steps (cat is ~10 ms)
    secs = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    rss_kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr).group(1))
    cpu = sum(float(re.search(rf"{k} time \(seconds\): ([\d.]+)", r.stderr).group(1))
              for k in ("User", "System"))
    LAST_CPU[0] = cpu
    return secs, rss_kb / 1024


#: CPU seconds (user + system, all threads) of the last :func:`timed` command: steadier than
#: the wall time on a shared machine, where other jobs take the cores
LAST_CPU = [0.0]


def deltacomp(args: list[str], files: dict[str, str]) -> list[str]:
    return [sys.executable, "-m", "deltacomp", *(a.format(**files) for a in args)]


def timed_in(src: str | None, cmd: list[str]) -> tuple[float, float]:
    """:func:`timed` with ``PYTHONPATH=src`` (None: this checkout's ``src``)."""
    return timed(cmd, dict(os.environ, PYTHONPATH=src or SRC))


def compare(before: str, names: list[str], rows: int, files: dict[str, str], repeat: int) -> list[dict]:
    """Interleaved A/B wall times of each command: before (``PYTHONPATH=before``), after (this
    checkout), alternating, ``repeat`` pairs; the first of each pair swaps every round."""
    out = []
    print(f"\ninterleaved, {repeat} pairs per command; load average {os.getloadavg()[0]:.2f} "
          f"(1 min) at the start")
    print(f"{'command, s':<12}{'before best':>12}{'median':>9}{'after best':>12}{'median':>9}"
          f"{'ratio best':>11}{'ratio med':>10}")
    for name in names:
        walls = {"before": [], "after": []}
        cpus = {"before": [], "after": []}
        for k in range(repeat):
            order = ("before", "after") if k % 2 == 0 else ("after", "before")
            for side in order:
                w, _ = timed_in(before if side == "before" else None, deltacomp(COMMANDS[name], files))
                walls[side].append(w)
                cpus[side].append(LAST_CPU[0])
        for what, v in (("wall", walls), ("cpu", cpus)):
            b, a = sorted(v["before"]), sorted(v["after"])
            mb, ma = b[len(b) // 2], a[len(a) // 2]
            print(f"{name + ' ' + what:<12}{b[0]:>12.2f}{mb:>9.2f}{a[0]:>12.2f}{ma:>9.2f}"
                  f"{b[0] / a[0]:>11.2f}{mb / ma:>10.2f}")
            out.append({"command": name, "rows": rows, "measure": what, "before_s": v["before"],
                        "after_s": v["after"], "ratio_best": b[0] / a[0], "ratio_median": mb / ma})
    print(f"load average {os.getloadavg()[0]:.2f} (1 min) at the end")
    return out


PHASES = r"""
import sys, time
t = [time.perf_counter()]
out = {}
def lap(name):
    now = time.perf_counter(); out[name] = out.get(name, 0.0) + now - t[0]; t[0] = now
import numpy as np; lap("import numpy")
import pyarrow, pyarrow.compute, pyarrow.csv; lap("import pyarrow")
import deltacomp as dc
from deltacomp.cli import build_parser
from deltacomp.backends import skip_numba_blas_probe
skip_numba_blas_probe()  # as cli.main does
build_parser("ik"); lap("import deltacomp + ik's parser")
import numba; lap("import numba")
robot = dc.DeltaRobot.paper()
robot.solve_inverse(np.array([[0.0, -500.0, 0.0]] * 5000)); lap("first kernel call (numba start-up, cache load)")
from deltacomp.io import ChunkWriter, read_chunks
from deltacomp.cli._common import CLI_CHUNK_ROWS, output_columns, output_data, rows_amplification
names = ["theta1_deg", "theta2_deg", "theta3_deg"]
with read_chunks(sys.argv[1], ["x_mm", "y_mm", "z_mm"], chunk_rows=CLI_CHUNK_ROWS) as rd,         ChunkWriter(sys.argv[2], output_columns(rd.columns, names)) as w:
    lap("open")
    it = iter(rd)
    while True:
        try:
            ch = next(it)
        except StopIteration:
            break
        lap("read and parse")
        res = robot.solve_inverse(ch.floats); lap("inverse (kernel)")
        rows_amplification(robot, ch.floats, res.theta, res.reachable, exact_above=1e3)
        lap("singular-pose check (amplification bound)")
        deg = np.degrees(res.theta)
        data = output_data(ch, names, [deg[:, 0], deg[:, 1], deg[:, 2]]); lap("degrees")
        w.write(data); lap("format and write")
lap("commit (rename)")
import json; print(json.dumps(out))
"""


def phases(points: Path, out: Path) -> dict[str, float]:
    """``ik``'s steps timed in one process (see the module)."""
    r = subprocess.run([sys.executable, "-c", PHASES, str(points), str(out)], capture_output=True,
                       text=True, check=True, env=dict(os.environ, PYTHONPATH=SRC))
    return json.loads(r.stdout.strip().splitlines()[-1])


def profile(name: str, files: dict[str, str], out: Path) -> str:
    """The top of a cProfile of one run of ``name`` (cumulative time)."""
    prof = out / f"{name}.prof"
    args = [a.format(**files) for a in COMMANDS[name]]
    script = out / "run_deltacomp.py"
    script.write_text("import sys\nfrom deltacomp.cli import main\nsys.exit(main(sys.argv[1:]))\n")
    subprocess.run([sys.executable, "-m", "cProfile", "-o", str(prof), str(script), *args],
                   check=True)
    import io
    import pstats

    buf = io.StringIO()
    pstats.Stats(str(prof), stream=buf).sort_stats("tottime").print_stats(15)
    return buf.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", default="1e6,5e6", help="row counts, comma separated (default 1e6,5e6)")
    ap.add_argument("--commands", default=",".join(COMMANDS), help="commands to time")
    ap.add_argument("--dir", help="folder for the files (default: a temporary one)")
    ap.add_argument("--json", help="also write the results as JSON")
    ap.add_argument("--profile", metavar="COMMAND", help="cProfile one run of COMMAND on the first --rows")
    ap.add_argument("--compare", metavar="SRC", help="also time each command interleaved against "
                    "the package under SRC (PYTHONPATH=SRC)")
    ap.add_argument("--repeat", type=int, default=5, help="pairs per command with --compare (default 5)")
    ap.add_argument("--phases", action="store_true", help="also time ik's steps in one process")
    ap.add_argument("--fresh-out", action="store_true", help="remove each command's output "
                    "before it runs (default: it replaces the previous run's)")
    a = ap.parse_args()
    FRESH_OUT[0] = a.fresh_out
    rows_list = [int(float(r)) for r in a.rows.split(",")]
    names = [c for c in a.commands.split(",") if c]
    tmp = tempfile.TemporaryDirectory(dir=a.dir) if a.dir is None or Path(a.dir).exists() else None
    d = Path(tmp.name if tmp else a.dir)
    d.mkdir(parents=True, exist_ok=True)  # a --dir that does not exist yet is made and kept
    print(f"machine: {machine()}")
    print(f"python {platform.python_version()}, numpy {np.__version__}")
    # warm the numba cache (the kernels compile once, then load from the cache)
    warm = d / "warm.csv"
    make_points(warm, 200_000)
    wf = {"P": str(warm), "A": str(d / "ik.csv"), "D": str(d)}
    for name in ("ik", "fk", "errors", "compensate"):
        timed(deltacomp(COMMANDS[name], wf))
    results = []
    for rows in rows_list:
        p = d / f"points_{rows}.csv"
        make_points(p, rows)
        size = p.stat().st_size
        files = {"P": str(p), "A": str(d / "ik.csv"), "D": str(d)}
        cat_s, _ = timed(["sh", "-c", f'cat "{p}" > /dev/null'])
        # and writing the same bytes to a new file (the outputs are 2-4x the input)
        cp_s, _ = timed(["sh", "-c", f'cat "{p}" > "{d}/copy.csv" && rm "{d}/copy.csv"'])
        print(f"\n{rows:,} rows, {size / 2**20:.0f} MiB; cat: {cat_s:.3f} s, cat > copy: {cp_s:.3f} s; "
              f"load average {os.getloadavg()[0]:.2f}")
        print(f"{'command':<12}{'wall s':>9}{'rows/s':>13}{'peak RSS MB':>13}{'x cat':>8}  goal")
        need_ik = "fk" in names and "ik" not in names
        for name in (["ik"] if need_ik else []) + names:
            wall, rss = timed(deltacomp(COMMANDS[name], files))
            rate = rows / wall
            goal = []
            g = GOALS.get((name, "rows_per_s"))
            if g and rows == 1_000_000:
                goal.append(f"rows/s >= {g:,.0f}: {'met' if rate >= g else 'NOT met'}")
            if name in ("ik", "errors", "compensate") and rows >= 5_000_000:
                goal.append(f"RSS <= {RSS_GOAL_MB} MB: {'met' if rss <= RSS_GOAL_MB else 'NOT met'}")
            print(f"{name:<12}{wall:>9.2f}{rate:>13,.0f}{rss:>13.0f}{wall / cat_s:>8.1f}  "
                  + "; ".join(goal))
            results.append({"command": name, "rows": rows, "bytes": size, "wall_s": wall,
                            "rows_per_s": rate, "peak_rss_mb": rss, "cat_s": cat_s,
                            "ratio_to_cat": wall / cat_s, "copy_s": cp_s, "cpu_s": LAST_CPU[0]})
        if a.compare:
            results += compare(a.compare, names, rows, files, a.repeat)
        if a.phases and rows == rows_list[0]:
            ph = phases(p, d / "phases.csv")
            print(f"\nik's steps in one process, {rows:,} rows (s):")
            for k, v in ph.items():
                print(f"  {k:<48}{v:7.3f}")
            print(f"  {'total':<48}{sum(ph.values()):7.3f}")
            results.append({"phases": ph, "rows": rows})
        p.unlink() if rows != rows_list[0] or not (a.profile or a.phases) else None
    if a.profile:
        p = d / f"points_{rows_list[0]}.csv"
        files = {"P": str(p), "A": str(d / "ik.csv"), "D": str(d)}
        print(f"\ncProfile of {a.profile} on {rows_list[0]:,} rows (tottime):")
        print(profile(a.profile, files, d))
    if a.json:
        Path(a.json).write_text(json.dumps({"machine": machine(), "results": results}, indent=1))
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
