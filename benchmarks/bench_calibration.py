"""Benchmark of calibration (issue 5), run by hand: prints a table of timings and accuracies.

    PYTHONPATH=src python benchmarks/bench_calibration.py [--repeat 5]

Every case simulates a robot with Table-2-size errors in random directions (uniform in +-0.02 mm
or rad on all 25 parameters), measures it with 0.01 mm normal noise per coordinate, calibrates
from the nominal robot and checks the prediction on 1000 fresh random poses. Time is wall-clock
of one `calibrate` call (median over --repeat seeds, after one warm-up call); the cold first
call in a fresh interpreter (scipy imports included) is reported separately.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import deltacomp as dc  # noqa: E402
from deltacomp import calibration as cal  # noqa: E402
from deltacomp import errormap as em  # noqa: E402

NOISE = 0.01


def random_errors(rng):
    return dc.ErrorParams.from_vector(rng.uniform(-0.02, 0.02, 25))


def rms3(d):
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))


def cold_call() -> float:
    code = (
        "import time, numpy as np, deltacomp as dc; from deltacomp import calibration as cal\n"
        "nom = dc.DeltaRobot.paper(); th = cal.random_poses(nom, 30, 0)\n"
        "m = cal.simulate_positions(dc.DeltaRobot.paper_table2(), th, rng=0).measurements\n"
        "t = time.perf_counter(); cal.calibrate(nom, m); print(time.perf_counter() - t)\n"
    )
    src = str(Path(__file__).resolve().parents[1] / "src")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": src, "PATH": "/usr/bin:/bin"})
    return float(out.stdout.strip())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    nom = dc.DeltaRobot.paper()
    t = time.perf_counter()
    plan = cal.plan_poses(nom, 30)
    t_plan = time.perf_counter() - t
    t = time.perf_counter()
    plan_e = cal.plan_poses(nom, 30, criterion="E")
    t_plan_e = time.perf_counter() - t
    plan_f = cal.plan_poses(nom, 30, frame=True)
    from scipy.spatial.transform import Rotation

    frame = cal.InstrumentFrame(np.array([1500.0, -200.0, 800.0, 0, 0, 0]),
                                Rotation.from_euler("xyz", [20, -35, 140], degrees=True).as_matrix())

    def case_positions(rng, true):
        return cal.simulate_positions(true, plan.theta, noise_mm=NOISE, rng=rng).measurements, {}

    def case_random_positions(rng, true):
        th = cal.random_poses(nom, 30, rng)
        return cal.simulate_positions(true, th, noise_mm=NOISE, rng=rng).measurements, {}

    def case_frame(rng, true):
        return cal.simulate_positions(true, plan_f.theta, noise_mm=NOISE, rng=rng, frame=frame).measurements, {"frame": True}

    def case_outliers(rng, true):
        return cal.simulate_positions(true, plan.theta, noise_mm=NOISE, rng=rng, outlier_fraction=0.05,
                                      outlier_mm=(3.0, 8.0)).measurements, {"loss": "soft_l1"}

    def case_distances(rng, true):
        ta, tb = cal.random_poses(nom, 50, rng), cal.random_poses(nom, 50, rng)
        return cal.simulate_distances(true, ta, tb, noise_mm=NOISE, rng=rng).measurements, {}

    cases = [
        ("positions, 30 planned poses", case_positions, "pos"),
        ("positions, 30 random poses", case_random_positions, "pos"),
        ("positions + frame, 30 planned", case_frame, "frame"),
        ("positions, 5% outliers, soft_l1", case_outliers, "pos"),
        ("distances only, 50 pairs", case_distances, "dist"),
    ]
    # warm-up
    m, kw = case_positions(np.random.default_rng(99), nom.with_errors(random_errors(np.random.default_rng(99))))
    cal.calibrate(nom, m, **kw)
    print(f"{'case':34s} {'rows':>5s} {'fit':>4s} {'time ms':>9s} {'max ms':>8s} {'pred RMS mm':>12s} "
          f"{'worst RMS':>10s} {'max|z|':>7s}")
    for name, make, kind in cases:
        times, rmss, zmax = [], [], []
        for seed in range(args.repeat):
            rng = np.random.default_rng(seed)
            true = nom.with_errors(random_errors(rng))
            m, kw = make(rng, true)
            t = time.perf_counter()
            res = cal.calibrate(nom, m, **kw)
            times.append(time.perf_counter() - t)
            th = nom.inverse(cal.Workspace.default(nom).sample(rng, 1000))
            if kind == "pos":
                rmss.append(rms3(res.robot.forward(th) - true.forward(th)))
            elif kind == "frame":
                rmss.append(rms3(res.frame.apply(res.robot.forward(th)) - frame.apply(true.forward(th))))
            else:
                tb = np.roll(th, 1, axis=0)
                dp = np.linalg.norm(res.robot.forward(th) - res.robot.forward(tb), axis=-1)
                dt = np.linalg.norm(true.forward(th) - true.forward(tb), axis=-1)
                rmss.append(float(np.sqrt(np.mean((dp - dt) ** 2))))
            if kind != "frame":
                zmax.append(float(np.max(np.abs((res.estimate_vector() - res.base_values(true.errors))
                                                / res.std_errors()))))
        rows = m.n_positions + m.n_distances
        z = f"{np.median(zmax):7.2f}" if zmax else "    n/a"
        print(f"{name:34s} {rows:5d} {len(res.fitted):4d} {1e3 * np.median(times):9.1f} {1e3 * max(times):8.1f} "
              f"{np.median(rmss):12.4f} {max(rmss):10.4f} {z}")
    print("(pred RMS: 3-D RMS over 1000 fresh poses, median over seeds; distances case: RMS of the "
          "predicted distance of 1000 fresh pairs; frame case: in the instrument frame)")
    print(f"\ncold first calibrate() in a fresh interpreter (imports scipy.optimize): {cold_call():.2f} s")
    print(f"plan_poses(n=30, D): {t_plan:.2f} s -> {plan.summary()}")
    print(f"plan_poses(n=30, E): {t_plan_e:.2f} s -> cond {plan_e.cond:.4g}, sigma_min {plan_e.sigma_min:.4g}")
    # error map against the model
    rng = np.random.default_rng(7)
    true = nom.with_errors(random_errors(rng))
    targets = cal.Workspace.default(nom).sample(rng, 1000)
    print(f"\n{'measured poses':>16s} {'map comp RMS':>13s} {'(inside hull)':>14s} {'model comp RMS':>15s} "
          f"{'CV map':>8s} {'CV model':>9s} {'map build s':>12s}")
    for n in (30, 100, 300):
        th = plan.theta if n == 30 else cal.random_poses(nom, n, rng)
        m = cal.simulate_positions(true, th, noise_mm=NOISE, rng=rng).measurements
        t = time.perf_counter()
        emap = em.build_error_map(nom, m)
        tb = time.perf_counter() - t
        comp = emap.compensate(targets)
        e_map = np.linalg.norm(true.forward(comp.theta) - targets, axis=-1)
        res = cal.calibrate(nom, m)
        e_mod = np.linalg.norm(true.forward(res.robot.inverse(targets)) - targets, axis=-1)
        c = em.compare_with_model(nom, m)
        r = lambda v: float(np.sqrt(np.mean(v * v)))  # noqa: E731
        print(f"{n:16d} {r(e_map):13.4f} {r(e_map[comp.inside]):14.4f} {r(e_mod):15.4f} {c.map_rms_mm:8.4f} "
              f"{c.model_rms_mm:9.4f} {tb:12.2f}")
    e0 = np.linalg.norm(true.forward(nom.inverse(targets)) - targets, axis=-1)
    print(f"(no compensation: RMS {np.sqrt(np.mean(e0 ** 2)):.3f} mm; comp RMS = |actual tool - target| over "
          "1000 random targets; CV = 5-fold held-out prediction of the measured positions, noise included)")


if __name__ == "__main__":
    main()
