"""Benchmark of the Monte Carlo tolerance analysis (run by hand, not by pytest).

    PYTHONPATH=src python benchmarks/bench_tolerance.py                 # 1e6 robots x 31 points
    PYTHONPATH=src python benchmarks/bench_tolerance.py --samples 3.3e6 # ~1e8 robot-points
    PYTHONPATH=src python benchmarks/bench_tolerance.py --json out.json

Target (issue 6): 1e6 sampled robots x 31 points of the paper's trajectory (3.1e7 exact
evaluations) in under 10 s on the 2-core machine, memory bounded by the chunk size. Prints the
wall time (median of --repeat runs), the throughput, the kinematics backend, and the peak
resident memory of the process (``ru_maxrss``) next to its resident memory before the runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import time


def rss_mib() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=float, default=1e6, help="sampled robots (default 1e6)")
    ap.add_argument("--tolerances", default="paper-table2", help="tolerance file or 'paper-table2'")
    ap.add_argument("--workers", type=int, default=None, help="threads (default: CPUs)")
    ap.add_argument("--chunk-size", type=int, default=None, help="robots per chunk")
    ap.add_argument("--repeat", type=int, default=1, help="runs; the median is reported")
    ap.add_argument("--spec-mm", type=float, default=10.0)
    ap.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    args = ap.parse_args(argv)

    import deltacomp as dc
    from deltacomp import kinematics
    from deltacomp.tolerance import load_tolerances, run_monte_carlo

    robot = dc.DeltaRobot.paper()
    tol = load_tolerances(args.tolerances)
    pts = dc.paper_trajectory(dc.paper_times())
    n = int(args.samples)
    backend = getattr(kinematics, "backend", None)
    backend = backend() if callable(backend) else "numpy (reference)"
    # warm-up (imports, any compilation) on a small run
    run_monte_carlo(robot, tol, pts, 4096, spec_mm=args.spec_mm, workers=args.workers)
    base = rss_mib()
    times, res = [], None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = run_monte_carlo(robot, tol, pts, n, seed=0, spec_mm=args.spec_mm, workers=args.workers,
                              chunk_size=args.chunk_size, progress=True)
        times.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t = statistics.median(times)
    evals = n * pts.shape[0]
    out = {
        "samples": n, "points": int(pts.shape[0]), "robot_points": evals,
        "workers": res.run["workers"], "chunk_size": res.run["chunk_size"],
        "chunk_robots": res.run["chunk_robots"], "chunk_points": res.run["chunk_points"],
        "chunks": res.run["chunks"],
        "backend": str(backend), "cpus": os.cpu_count(), "times_s": times, "median_s": t,
        "robot_points_per_s": evals / t, "rss_before_mib": base, "peak_rss_mib": peak,
        "overall_p95_mm": float(res.overall_percentiles[3, 1]),
        "largest_share": res.shares.ranking()[0],
    }
    print(f"tolerance Monte Carlo: {n:.3g} robots x {pts.shape[0]} points = {evals:.3g} exact evaluations")
    print(f"  backend {out['backend']}, {out['workers']} workers, chunks of {out['chunk_robots']} robots x "
          f"{out['chunk_points']} points ({out['chunks']} chunks)")
    print(f"  time {t:.2f} s (median of {len(times)}: {', '.join(f'{x:.2f}' for x in times)}), "
          f"{evals / t / 1e6:.2f} M robot-points/s; target < 10 s for 1e6 x 31")
    print(f"  memory: RSS {base:.0f} MiB before the runs, peak {peak:.0f} MiB")
    print(f"  overall p95 of the error length {out['overall_p95_mm']:.4g} mm, largest share "
          f"{out['largest_share']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
