"""Singular poses of the paper's robots (issue 16): the numbers quoted in the README.

    PYTHONPATH=src python benchmarks/singular.py [--backend numpy|numba] [--n 200000]

1. Shells just inside the singular sphere |p - (0, -a, 0)| = c (points below its centre):
   inverse, then forward; how many poses the forward accepts, the worst error of an accepted
   one against the point, and the largest ratio of that error to the stated bound.
2. The README's workspace grid (y -560..-400, x, z +-400 mm, 5 mm) with paper-table2: the
   amplification's distribution and which exact errors above 10x the grid's median pass
   without a near-singular flag at a few thresholds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import deltacomp as dc
from deltacomp import kinematics as kin


def shells(n: int) -> None:
    rng = np.random.default_rng(0)
    for name in ("paper", "paper-table2"):
        robot = dc.load_robot(name)
        for inside in (1e-3, 1e-5, 1e-6, 1e-8):
            v = rng.normal(size=(n, 3))
            v /= np.linalg.norm(v, axis=1, keepdims=True)
            v[:, 1] = -np.abs(v[:, 1])
            P = np.array([0.0, -200.0, 0.0]) + v * (400.0 - inside)
            inv = robot.solve_inverse(P)
            fw = robot.solve_forward(inv.theta[inv.reachable])
            e = np.linalg.norm(fw.points - P[inv.reachable], axis=1)
            acc = fw.reachable
            print(f"{name:13s} {inside:7.0e} mm inside: {int(inv.reachable.sum())} reachable, "
                  f"{int(acc.sum())} accepted, reasons {np.bincount(fw.reason, minlength=5).tolist()}, "
                  f"worst accepted error {e[acc].max():.3g} mm, max error/bound "
                  f"{(e[acc] / fw.bound[acc]).max():.3f}")


def cloud(n: int) -> None:
    """The issue's cloud: ``n`` random points in a box around the workspace, in chunks of 1e6;
    every reachable point through the forward. Before: about 20 of 980,000 accepted points per
    robot missed fk(ik(p)) = p by more than 1e-6 mm (worst 6.8e-3 mm on paper-table2)."""
    rng = np.random.default_rng(1)
    for name in ("paper", "paper-table2"):
        robot = dc.load_robot(name)
        tot = acc_n = over_bound = over_um = refused = 0
        worst = 0.0
        for k in range(0, n, 1_000_000):
            P = rng.uniform([-700, -1000, -700], [700, 0, 700], (min(1_000_000, n - k), 3))
            inv = robot.solve_inverse(P)
            fw = robot.solve_forward(inv.theta[inv.reachable])
            e = np.linalg.norm(fw.points - P[inv.reachable], axis=1)
            acc = fw.reachable
            tot += int(inv.reachable.sum())
            acc_n += int(acc.sum())
            refused += int((fw.reason == 4).sum())
            over_bound += int((e[acc] > fw.bound[acc]).sum())
            over_um += int((e[acc] > 1e-6).sum())
            worst = max(worst, float(e[acc].max()))
        print(f"{name:13s} cloud of {n}: {tot} reachable, {acc_n} accepted, {refused} refused as near "
              f"singular, {over_bound} accepted beyond their bound, {over_um} accepted off by > 1e-6 mm, "
              f"worst {worst:.3g} mm")


def grid() -> None:
    ax = np.arange(-400, 400.1, 5.0)
    G = np.stack(np.meshgrid(ax, np.arange(-560, -399.9, 5.0), ax, indexing="ij"), -1).reshape(-1, 3)
    nom, act = dc.DeltaRobot.paper(), dc.DeltaRobot.paper_table2()
    th, ok = nom.inverse(G, unreachable="mask")
    P, th = G[ok], th[ok]
    amp = dc.amplification(nom, P, th).length
    fw = act.solve_forward(th)
    amp_a = np.full(len(P), np.inf)
    amp_a[fw.reachable] = dc.amplification(act, fw.points[fw.reachable], th[fw.reachable]).length
    A = np.fmax(amp, amp_a)
    e = np.linalg.norm(fw.points - P, axis=-1)
    med = np.nanmedian(e)
    big = e > 10 * med
    print(f"grid: {len(P)} reachable points, forward reasons {np.bincount(fw.reason).tolist()}, "
          f"median exact error {med:.3f} mm, {int(big.sum())} above 10x the median")
    print("nominal amplification percentiles 50/90/99/99.9 (mm/mm):",
          np.round(np.nanpercentile(amp, [50, 90, 99, 99.9]), 2).tolist())
    for T in (10, 15, 20, 50):
        print(f"threshold {T:>3} mm/mm: {int((A > T).sum())} flagged ({100 * (A > T).mean():.1f} %), "
              f"{int((big & ~(A > T)).sum())} errors above 10x median unflagged, largest unflagged "
              f"error {np.nanmax(np.where(A > T, np.nan, e)):.1f} mm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", choices=["numpy", "numba"], default="numpy")
    ap.add_argument("--n", type=int, default=200_000, help="points per shell")
    ap.add_argument("--cloud", type=float, default=0, help="points of the random cloud (e.g. 1e7)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    with kin.use_backend(args.backend):
        shells(args.n)
        grid()
        if args.cloud:
            cloud(int(args.cloud))
    print(f"backend {kin.backend() if args.backend == 'numba' else 'numpy'}, {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
