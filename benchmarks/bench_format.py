#!/usr/bin/env python
"""Float64-to-text benchmark: the compiled shortest formatter against Arrow's cast and ``repr``
(run by hand; never part of the test suite).

    PYTHONPATH=src python benchmarks/bench_format.py                  # 3e6 doubles, 7 repeats
    PYTHONPATH=src python benchmarks/bench_format.py --n 1e6 --repeat 5 --chunk 65536
    PYTHONPATH=src python benchmarks/bench_format.py --json results/format.json

Data sets (``--n`` doubles each, seed 0): ``uniform`` (-180..180, like angles in degrees),
``bits`` (random 64-bit patterns viewed as float64: every exponent, NaNs included), and
``rounded`` (-1000..1000 rounded to 3 decimals, like hand-written mm: short texts). Methods, one
call each per repeat, interleaved (kernel, cast, repr, kernel, cast, repr, ...) so that a change
of the machine's load hits all of them alike:

kernel  ``deltacomp.io._shortest.format_shortest(x)`` -> ``pyarrow.StringArray`` (buffers included)
cast    ``pyarrow.compute.cast(pa.array(x), pa.string())`` (what ``io.ChunkWriter`` calls today)
repr    ``[repr(v) for v in x.tolist()]`` (Python's shortest digits; another layout)

``--lines`` times whole CSV rows instead, as ``deltacomp ik`` writes them: three pass-through
text columns (Arrow's text of uniform -500..500 mm) and three float columns (the data set, as
``(n/3, 3)``), per ``--chunk`` rows (default 16,384, the CLI's chunk), by

lines   ``deltacomp.io._shortest.csv_lines`` (the floats formatted straight into the lines, the
        texts copied in: what ``io.ChunkWriter`` does when numba is loaded)
joined  ``format_shortest`` per float column, then Arrow's CSV writer joining the six columns
        (what it did before)
arrow   Arrow's cast of the floats, then its CSV writer (without numba)

each into an in-memory ``io.BytesIO``, checked byte-identical first; reported per row.

With ``--chunk K`` the array is formatted in slices of K values, as the point-file writer does
(``ChunkWriter``'s default chunk is 2**16 rows), each slice's result dropped before the next.
Before timing, the kernel's texts are checked equal to the cast's (the benchmark stops if not).
Reported per data set and method: the median ns a number over the repeats, wall
(``perf_counter``) and CPU time of the thread (``thread_time``: on a shared machine it leaves out
the slices other jobs took), and the ratios cast / kernel and repr / kernel; the machine
(``platform``, /proc/cpuinfo's model name, the load average before and after).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import cpu_model  # noqa: E402


def data_sets(n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {
        "uniform": rng.uniform(-180.0, 180.0, n),
        "bits": rng.integers(0, 2**64, n, dtype=np.uint64).view(np.float64),
        "rounded": np.round(rng.uniform(-1000.0, 1000.0, n), 3),
    }


def methods(chunk: int) -> dict:
    import pyarrow as pa
    import pyarrow.compute as pc

    from deltacomp.io._shortest import format_shortest

    def chunked(f):
        if chunk <= 0:
            return f

        def run(x):
            # each chunk's text dropped before the next, as the writer does (kept, every chunk
            # would be fresh memory to fault in)
            for i in range(0, len(x), chunk):
                f(x[i:i + chunk])
        return run

    return {
        "kernel": chunked(format_shortest),
        "cast": chunked(lambda x: pc.cast(pa.array(x), pa.string())),
        "repr": chunked(lambda x: [repr(v) for v in x.tolist()]),
    }


def line_methods(chunk: int) -> dict:
    import io

    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pcsv

    from deltacomp.io._shortest import csv_lines, format_shortest

    options = pcsv.WriteOptions(include_header=False, quoting_style="none")

    def arrow_join(cols):
        buf = io.BytesIO()
        pcsv.write_csv(pa.table(cols, names=[f"c{i}" for i in range(len(cols))]), buf,
                       write_options=options)
        return buf.getvalue()

    def each_chunk(f):
        def run(case):
            texts, theta = case
            out = io.BytesIO()
            for i in range(0, len(theta), chunk):
                out.write(f([t.slice(i, chunk) for t in texts], theta[i:i + chunk]))
            return out.getvalue()
        return run

    return {
        "lines": each_chunk(lambda t, th: memoryview(csv_lines(t + [th[:, j].copy() for j in range(3)]))),
        "joined": each_chunk(lambda t, th: arrow_join(t + [format_shortest(th[:, j]) for j in range(3)])),
        "arrow": each_chunk(lambda t, th: arrow_join(
            t + [pc.cast(pa.array(th[:, j].copy()), pa.string()) for j in range(3)])),
    }


def line_case(x: np.ndarray) -> tuple:
    import pyarrow as pa
    import pyarrow.compute as pc

    rows = len(x) // 3
    xyz = np.random.default_rng(1).uniform(-500.0, 500.0, (rows, 3))
    texts = [pc.cast(pa.array(xyz[:, j].copy()), pa.string()) for j in range(3)]
    return texts, x[: 3 * rows].reshape(rows, 3)


def check_equal(x: np.ndarray) -> None:
    import pyarrow as pa
    import pyarrow.compute as pc

    from deltacomp.io._shortest import format_shortest

    if not format_shortest(x).equals(pc.cast(pa.array(x), pa.string())):
        raise SystemExit("bench_format: the kernel's texts differ from Arrow's cast: not timed")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=float, default=3e6, help="doubles per data set (default 3e6)")
    ap.add_argument("--repeat", type=int, default=7, help="interleaved repeats (default 7)")
    ap.add_argument("--chunk", type=int, default=0,
                    help="format in slices of this many values (default 0: the whole array)")
    ap.add_argument("--skip-repr", action="store_true", help="leave out repr (the slowest)")
    ap.add_argument("--lines", action="store_true",
                    help="time whole CSV rows (3 text + 3 float columns) instead of one column")
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args(argv)
    n = int(args.n)

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    from deltacomp.io._shortest import format_shortest
    format_shortest(np.array([1.5]))  # compile, or load the cached machine code
    warm_s = time.perf_counter() - t0

    sets = data_sets(n)
    if args.lines:
        chunk = args.chunk or 16_384
        meths = line_methods(chunk)
        sets = {name: line_case(x) for name, x in sets.items()}
        per = len(next(iter(sets.values()))[1])  # rows
        first = "lines"
    else:
        meths = methods(args.chunk)
        per = n
        first = "kernel"
    if args.skip_repr:
        meths.pop("repr", None)
    results: dict = {}
    for name, x in sets.items():
        if args.lines:
            outs = {m: f(x) for m, f in meths.items()}
            if len(set(outs.values())) != 1:
                raise SystemExit("bench_format: the line writers' bytes differ: not timed")
        else:
            check_equal(x)
        wall: dict[str, list[float]] = {m: [] for m in meths}
        cpu: dict[str, list[float]] = {m: [] for m in meths}
        for _ in range(args.repeat):
            for m, f in meths.items():
                t_w, t_c = time.perf_counter(), time.thread_time()
                out = f(x)
                cpu[m].append(time.thread_time() - t_c)
                wall[m].append(time.perf_counter() - t_w)
                del out
        res = {m: {"wall_ns": statistics.median(wall[m]) / per * 1e9,
                   "cpu_ns": statistics.median(cpu[m]) / per * 1e9} for m in meths}
        for m in meths:
            if m != first:
                res[m]["wall_ratio_to_kernel"] = res[m]["wall_ns"] / res[first]["wall_ns"]
                res[m]["cpu_ratio_to_kernel"] = res[m]["cpu_ns"] / res[first]["cpu_ns"]
        results[name] = res

    report = {
        "machine": {"cpu": cpu_model(), "logical_cpus": os.cpu_count(),
                    "platform": platform.platform(), "python": platform.python_version(),
                    "loadavg_before": load_before, "loadavg_after": os.getloadavg()},
        "n": n, "repeat": args.repeat, "chunk": args.chunk, "lines": args.lines,
        "per": "row (3 text + 3 float cells)" if args.lines else "number",
        "kernel_warm_s": warm_s, "results": results,
    }
    m = report["machine"]
    print(f"machine: {m['cpu']}, {m['logical_cpus']} logical CPUs, {m['platform']}, "
          f"Python {m['python']}")
    print(f"load average before {tuple(round(v, 2) for v in m['loadavg_before'])}, "
          f"after {tuple(round(v, 2) for v in m['loadavg_after'])}")
    unit = "row" if args.lines else "num"
    print(f"n = {n} doubles a data set{f' ({per} rows)' if args.lines else ''}, {args.repeat} "
          f"interleaved repeats, chunk {chunk if args.lines else (args.chunk or 'whole array')}; "
          f"kernel warm-up {warm_s:.2f} s; medians (x: against {first}):")
    print(f"{'data':8} {'method':7} {'wall ns/' + unit:>12} {'cpu ns/' + unit:>11} {'wall x':>7} {'cpu x':>6}")
    for name, res in results.items():
        for meth, r in res.items():
            rw = f"{r['wall_ratio_to_kernel']:.2f}" if "wall_ratio_to_kernel" in r else "1"
            rc = f"{r['cpu_ratio_to_kernel']:.2f}" if "cpu_ratio_to_kernel" in r else "1"
            print(f"{name:8} {meth:7} {r['wall_ns']:12.1f} {r['cpu_ns']:11.1f} {rw:>7} {rc:>6}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
