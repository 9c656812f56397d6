#!/usr/bin/env python
"""System time of writing one output file in pieces of different sizes (run by hand; never part
of the test suite).

    python benchmarks/bench_write_size.py                 # 230 MB, 4 sizes, 3 rounds
    python benchmarks/bench_write_size.py --mb 110 --sizes 262144,1800000 --rounds 5

Each round writes ``--mb`` MB of fresh NumPy buffers (a new buffer a piece, as the point-file
writer makes a new chunk's text) to a file in the temporary folder, one ``write`` a piece, after
an ``os.sync()``, and reports wall and system time (``os.times``) per piece size; sizes are
interleaved within a round. ``io.stream.WRITE_BYTES`` was chosen from this: on the shared 2-core
Xeon VM single writes of a few MB cost up to 10x the system time of 256 KiB pieces, now and then.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def one(path: str, size: int, total: int) -> tuple[float, float]:
    os.sync()
    t, c0 = time.perf_counter(), os.times()
    with open(path, "wb") as f:
        for _ in range(max(total // size, 1)):
            f.write(memoryview(np.ones(size, np.uint8)))
    c1 = os.times()
    wall = time.perf_counter() - t
    os.remove(path)
    return wall, c1.system - c0.system


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mb", type=float, default=230, help="MB a file (default 230)")
    ap.add_argument("--sizes", default="65536,262144,1048576,3800000", help="piece sizes, bytes")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    total = int(args.mb * 2**20)
    rows: dict[int, list[tuple[float, float]]] = {s: [] for s in sizes}
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "out.bin")
        for _ in range(args.rounds):
            for s in sizes:
                rows[s].append(one(path, s, total))
    print(f"{args.mb:g} MB a file, {args.rounds} rounds; load average {os.getloadavg()[0]:.2f}")
    print(f"{'piece bytes':>12} {'wall s (each round)':>30} {'system s (each round)':>30}")
    for s, r in rows.items():
        print(f"{s:12d} {' '.join(f'{w:.3f}' for w, _ in r):>30} {' '.join(f'{c:.2f}' for _, c in r):>30}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
