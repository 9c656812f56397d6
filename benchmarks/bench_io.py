#!/usr/bin/env python
"""File I/O benchmark of deltacomp (run by hand; never part of the test suite).

    python benchmarks/bench_io.py                      # 1e6 rows x 6 columns, in a temp folder
    python benchmarks/bench_io.py --rows 200000 --repeat 3 --json io.json
    python benchmarks/bench_io.py --parsers            # also: pyarrow.csv vs csv vs numpy.loadtxt

Each case runs in a fresh subprocess (so its peak resident set size is its own, from
``os.wait4``) and reads a CSV of ``--rows`` rows x 6 float columns (3 float columns requested,
3 passed through), then writes it back with the 3 requested columns transformed:

cat             ``cat FILE > /dev/null`` (the floor: reading the bytes)
csv-module      the whole-file path every command used so far: ``io.read_csv`` + ``CsvTable.floats``
                + ``io.columns_from_arrays`` + ``io.write_csv`` (Python ``csv`` and ``repr``)
streaming       ``io.read_chunks`` + ``io.ChunkWriter`` (pyarrow.csv, default chunks of 2**16 rows)
streaming-pq    the same from and to ``.parquet``
read            ``io.read_chunks`` alone (the reading the point-file commands do)
read-arrow-mt   the same with Arrow's own threads on each block (``use_threads=True``, what
                the reader did before it parsed each block on one thread)

``--cases read,read-arrow-mt,cat`` runs only those (``csv-module`` takes ~30 s a run).

Reported: wall seconds (median of ``--repeat``), rows/s, peak RSS, and the ratios against
``cat`` and against ``csv-module`` measured in the same run; the machine is named.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import machine

CASES = {
    "cat": None,
    "csv-module": """
import numpy as np
from deltacomp import io
t = io.read_csv(IN)
f = t.floats(["x_mm", "y_mm", "z_mm"])
cols, rows = io.columns_from_arrays(t, ["x_mm", "y_mm", "z_mm"], list((f * 2.0).T))
io.write_csv(OUT, cols, rows)
""",
    "streaming": """
from deltacomp import io
XYZ = ["x_mm", "y_mm", "z_mm"]
with io.read_chunks(IN, XYZ) as r, io.ChunkWriter(OUT, r.columns) as w:
    for c in r:
        w.write(c.passthrough(drop=XYZ) | dict(zip(XYZ, (c.floats * 2.0).T)))
""",
    "read": """
from deltacomp import io
with io.read_chunks(IN, ["x_mm", "y_mm", "z_mm"]) as r:
    for c in r:
        pass
""",
}
CASES["read-arrow-mt"] = """
import pyarrow.csv as pcsv
_options = pcsv.ReadOptions
pcsv.ReadOptions = lambda **kw: _options(**{**kw, "use_threads": True})
""" + CASES["read"]


def make_input(path: Path, rows: int, seed: int = 0) -> None:
    import numpy as np

    rng = np.random.default_rng(seed)
    cols = ["x_mm", "y_mm", "z_mm", "a_deg", "b_deg", "c_deg"]
    with open(path, "w") as fh:
        fh.write("# benchmark input\n" + ",".join(cols) + "\n")
        step = 100_000
        for k in range(0, rows, step):
            block = rng.normal(size=(min(step, rows - k), 6)) * [100, 100, 100, 30, 30, 30]
            # full 17-digit reprs: the worst case for parsing and formatting
            fh.write("\n".join(",".join(map(repr, r)) for r in block.tolist()) + "\n")


def run_case(name: str, inp: Path, out: Path) -> tuple[float, int, float]:
    """(wall seconds, peak RSS bytes, CPU seconds: user + system, all threads) of one case in a
    fresh process."""
    if name == "cat":
        cmd = ["sh", "-c", f'cat "{inp}" > /dev/null']
    else:
        code = f"IN = {str(inp)!r}\nOUT = {str(out)!r}\n" + CASES[name]
        cmd = [sys.executable, "-c", code]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{name}: failed with status {status}")
    return wall, usage.ru_maxrss * 1024, usage.ru_utime + usage.ru_stime  # Linux: kilobytes


def python_startup() -> float:
    """Seconds to start Python and import deltacomp.io (included in every Python case)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import deltacomp.io"], check=True)
    return time.perf_counter() - t0


def parsers(inp: Path, repeat: int) -> dict[str, float]:
    """Seconds to parse the 3 float columns of ``inp`` with pyarrow.csv, the csv module and
    numpy.loadtxt (in this process)."""
    import csv

    import numpy as np
    import pyarrow as pa
    import pyarrow.csv as pcsv

    def arrow():
        t = pcsv.read_csv(inp, read_options=pcsv.ReadOptions(skip_rows=1),
                          convert_options=pcsv.ConvertOptions(include_columns=["x_mm", "y_mm", "z_mm"],
                                                              column_types={c: pa.float64() for c in ["x_mm", "y_mm", "z_mm"]}))
        return np.column_stack([t.column(i).to_numpy() for i in range(3)])

    def csv_module():
        with open(inp, newline="") as fh:
            r = csv.reader(fh)
            next(r), next(r)
            return np.array([[float(a), float(b), float(c)] for a, b, c, *_ in r])

    def loadtxt():
        return np.loadtxt(inp, delimiter=",", skiprows=2, usecols=(0, 1, 2))

    out = {}
    ref = None
    for name, fn in [("pyarrow.csv", arrow), ("csv module", csv_module), ("numpy.loadtxt", loadtxt)]:
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            a = fn()
            times.append(time.perf_counter() - t0)
        ref = a if ref is None else ref
        assert np.array_equal(a, ref), name  # all three parse exactly the same floats
        out[name] = statistics.median(times)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=float, default=1e6)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    ap.add_argument("--parsers", action="store_true", help="also compare the three CSV parsers")
    ap.add_argument("--no-parquet", action="store_true")
    ap.add_argument("--cases", help="comma separated cases (default: all; cat is always run)")
    ap.add_argument("--make-input", metavar="FILE", help=argparse.SUPPRESS)
    args = ap.parse_args()
    rows = int(args.rows)
    if args.make_input:
        make_input(Path(args.make_input), rows)
        return
    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        inp = d / "in.csv"
        # in a child: this process stays small (a child's peak RSS starts at its parent's)
        subprocess.run([sys.executable, __file__, "--make-input", str(inp), "--rows", str(rows)],
                       check=True)
        size = inp.stat().st_size
        print(f"input: {rows:,} rows x 6 columns, {size / 1e6:.1f} MB")
        cases = list(CASES) if not args.cases else ["cat"] + [
            c for c in args.cases.split(",") if c and c != "cat"]
        if not args.no_parquet and not args.cases:
            pq_in = d / "in.parquet"
            subprocess.run([sys.executable, "-c", f"IN = {str(inp)!r}\nOUT = {str(pq_in)!r}\n"
                            + CASES["streaming"]], check=True)
            CASES["streaming-pq"] = CASES["streaming"]
            cases.append("streaming-pq")
        startup = python_startup()
        results = {}
        for name in cases:
            src = d / "in.parquet" if name == "streaming-pq" else inp
            out = d / ("out.parquet" if name == "streaming-pq" else "out.csv")
            runs = [run_case(name, src, out) for _ in range(args.repeat)]
            wall = statistics.median(r[0] for r in runs)
            rss = max(r[1] for r in runs)
            cpu = statistics.median(r[2] for r in runs)
            results[name] = {"wall_s": wall, "cpu_s": cpu, "rows_per_s": rows / wall,
                             "peak_rss_mb": rss / 2**20}
        base_cat = results["cat"]["wall_s"]
        base_csv = results["csv-module"]["wall_s"] if "csv-module" in results else float("nan")
        print(f"python start + import deltacomp.io: {startup:.2f} s (in every case but cat)")
        print(f"{'case':<14}{'wall s':>9}{'CPU s':>8}{'rows/s':>14}{'peak RSS MB':>13}{'x cat':>9}"
              f"{'csv-module / case':>19}")
        for name, r in results.items():
            r["ratio_to_cat"] = r["wall_s"] / base_cat
            r["speedup_vs_csv_module"] = base_csv / r["wall_s"]
            print(f"{name:<14}{r['wall_s']:>9.2f}{r['cpu_s']:>8.2f}{r['rows_per_s']:>14,.0f}{r['peak_rss_mb']:>13.0f}"
                  f"{r['ratio_to_cat']:>9.1f}{r['speedup_vs_csv_module']:>19.1f}")
        extra = {}
        if args.parsers:
            extra = parsers(inp, args.repeat)
            print("parsing the 3 float columns (s, this process):")
            for k, v in extra.items():
                print(f"  {k:<14}{v:8.2f}   {rows / v:>12,.0f} rows/s")
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine(), "rows": rows, "input_bytes": size,
                                               "startup_s": startup, "cases": results, "parsers": extra},
                                              indent=2) + "\n")


if __name__ == "__main__":
    main()
