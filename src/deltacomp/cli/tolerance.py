"""``deltacomp tolerance`` (Monte Carlo tolerance analysis) and ``deltacomp workspace``
(reachable workspace and conditioning maps)."""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import DeltaCompError
from ..io import columns_from_arrays, write_csv
from ..kinematics import DEFAULT_MAX_AMPLIFICATION, REASONS
from ._common import POINT_COLUMNS, add_robot_option, read_points, robot_from_args, unreachable_rows_error

GRID_HELP = ("grid of points, e.g. 'plane=xz,y_mm=-500,x_mm=-150:150:31,z_mm=-150:150:31': every "
             "axis a value or start:stop:count in mm (inclusive); plane = the map's horizontal and "
             "vertical axes, the third axis gives the slices")
PERCENTILES = (50.0, 95.0, 99.0)


def _samples(text: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number such as 10000 or 1e6, got {text!r}") from None
    if not v.is_integer() or v < 1:
        raise argparse.ArgumentTypeError(f"the number of samples must be a whole number >= 1, got {text}")
    return int(v)


def _int_at_least(lo: int):
    """An argparse type: a whole number >= ``lo``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    return parse


_positive_int = _int_at_least(1)
_nonneg_int = _int_at_least(0)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tolerance",
        help="Monte Carlo tolerance analysis: error percentiles, reliability, shares per source",
        description="Sample N robots from a tolerance file, drive each with the nominal inverse "
        "kinematics and evaluate the exact position error at every point. Writes DIR/points.csv "
        "(input columns, then error statistics per point), DIR/sources.csv (share of the error "
        "variance per source and chain), DIR/summary.json and figures. Results depend only on "
        "the inputs and --seed, not on --chunk-size, --workers or --scheduler.",
    )
    add_robot_option(p, "paper")
    p.add_argument("--tolerances", required=True, metavar="TOL.toml",
                   help="tolerance file ([tolerances] with the robot file's error keys), or "
                   "'paper-table2' (uniform +-0.02 mm / rad on every source, Table 2)")
    p.add_argument("--samples", required=True, type=_samples, metavar="N",
                   help="number of sampled robots (e.g. 100000 or 1e6)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--in", dest="inp", metavar="POINTS.csv", help="points CSV with x_mm,y_mm,z_mm")
    src.add_argument("--trajectory", choices=["paper"], help="the paper's section 5 path")
    src.add_argument("--grid", metavar="SPEC", help=GRID_HELP + " (accuracy map)")
    p.add_argument("--step-s", type=float, default=0.1, help="time step of --trajectory in s (default 0.1)")
    p.add_argument("--spec-mm", type=float, metavar="E",
                   help="error-length limit for the kinematic reliability P(|dP| <= E)")
    p.add_argument("--confidence", type=float, default=0.95,
                   help="level of the reliability's Clopper-Pearson interval (default 0.95)")
    p.add_argument("--seed", type=_nonneg_int, default=0, help="random seed (default 0)")
    p.add_argument("--chunk-size", type=_positive_int, metavar="K",
                   help="robot-points per chunk, which bounds the memory: about 380 bytes x K per "
                   "worker (default 524288 = 2**19); a chunk is whole blocks of 2048 robots at a "
                   "range of points")
    p.add_argument("--histogram-mib", type=_positive_int, default=256, metavar="MIB",
                   help="memory for the percentile histograms (default 256); sets the percentile "
                   "accuracy: 0.1 %% up to 273 points, 0.4 %% for 961 (summary.json states it)")
    p.add_argument("--workers", type=_positive_int, metavar="W",
                   help="threads (local) or LocalCluster workers (dask); default: the CPUs")
    p.add_argument("--scheduler", choices=["local", "dask"], default="local",
                   help="local threads (default) or a dask.distributed cluster (pip install "
                   "\"deltacomp[dask]\")")
    p.add_argument("--address", metavar="tcp://HOST:PORT",
                   help="Dask scheduler to use (with --scheduler dask); default: start a LocalCluster")
    p.add_argument("--dask-timeout-s", type=float, default=5.0,
                   help="give up connecting to --address after this many seconds (default 5)")
    p.add_argument("--sobol-samples", type=_positive_int, default=1 << 16,
                   help="robots used for the Monte Carlo shares of variance (default 65536)")
    p.add_argument("--max-amplification", type=float, default=DEFAULT_MAX_AMPLIFICATION, metavar="X",
                   help="a sampled robot whose reached pose amplifies driven-arm errors by more than "
                   "X (mm of tool per mm, error amplification) is near a parallel singularity there: "
                   "counted in singular_fraction and left out of the statistics (default "
                   f"{DEFAULT_MAX_AMPLIFICATION:g})")
    p.add_argument("--map-percentile", type=float, default=95.0, choices=PERCENTILES,
                   help="percentile shown in the accuracy map of --grid (default 95)")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line on stderr")
    p.add_argument("--overwrite", action="store_true", help="replace DIR if it exists and is not empty")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.set_defaults(func=run_tolerance)

    p = sub.add_parser(
        "workspace",
        help="reachable workspace, conditioning and singularity (error amplification) maps on a grid",
        description="Reachability (with the per-chain reason where a point cannot be reached), "
        "conditioning and error amplification of the nominal robot on a grid, with the points "
        "near a parallel (type-II) singularity. Writes DIR/grid.csv, DIR/summary.json (per slice: "
        "how many reachable points are near singular and where), one conditioning map and one "
        "amplification map (with the singular locus) per slice.",
    )
    add_robot_option(p, "paper")
    p.add_argument("--grid", required=True, metavar="SPEC", help=GRID_HELP)
    from ._common import add_singular_options

    add_singular_options(p, refuse=False)  # --max-amplification (mm/mm)
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--overwrite", action="store_true", help="replace DIR if it exists and is not empty")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.set_defaults(func=run_workspace)


# --------------------------------------------------------------------------- output folder
class OutputDir:
    """Write into a temporary sibling folder; :meth:`commit` moves it into place, so a failed
    run leaves no partial output and never touches an existing folder unless asked."""

    def __init__(self, target: str, *, overwrite: bool = False):
        self.target = Path(target)
        parent = self.target.parent if str(self.target.parent) else Path(".")
        if not parent.is_dir():
            raise DeltaCompError(f"{self.target}: the parent folder {parent} does not exist")
        self.overwrite = overwrite
        self._check()
        self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.tmp-", dir=parent))

    def _check(self) -> None:
        t = self.target
        if t.exists() or t.is_symlink():
            if not t.is_dir():
                raise DeltaCompError(f"{t}: exists and is not a folder")
            if any(t.iterdir()) and not self.overwrite:
                raise DeltaCompError(f"{t}: folder exists and is not empty (use --overwrite to replace it)")

    def commit(self) -> None:
        self._check()
        t = self.target
        old = None
        if t.exists():
            if any(t.iterdir()):
                old = Path(tempfile.mkdtemp(prefix=f".{t.name}.old-", dir=t.parent))
                os.rmdir(old)
                os.rename(t, old)
            else:
                os.rmdir(t)
        os.rename(self.path, t)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)

    def __enter__(self) -> "OutputDir":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        f = float(x)
        return f if math.isfinite(f) else None
    return x


def _write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n", encoding="utf-8")


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    from ..plotting import save_figure

    save_figure(fig, path)
    plt.close(fig)


def _slice_name(base: str, grid, k: int) -> str:
    if grid.shape[0] == 1:
        return f"{base}.png"
    s = grid.slice_axis
    return f"{base}_{s}{grid.values(s)[k]:g}mm.png"


# --------------------------------------------------------------------------- tolerance
def _points_from_args(args, robot):
    """(names, arrays of the input columns, points (M, 3), table or None, x for plots, xlabel,
    workspace map or None)."""
    from ..trajectory import paper_times, paper_trajectory
    from ..workspace import GridSpec, workspace_map

    if args.inp is not None:
        table, pts = read_points(args.inp)
        res = robot.nominal().solve_inverse(pts)
        if not res.reachable.all():
            raise unreachable_rows_error(table, ~res.reachable, pts, res.reason, what="point",
                                         hint="remove the row(s) or use --grid for a map that skips them")
        x, xl = None, "point (row)"
        if "t_s" in table.columns:
            try:
                x, xl = table.floats(["t_s"])[:, 0], "t (s)"
            except DeltaCompError:
                x = None
        return table, None, pts, x, xl, None
    if args.trajectory is not None:
        t = paper_times(args.step_s)
        pts = paper_trajectory(t)
        return None, (["t_s", *POINT_COLUMNS], [t, pts[:, 0], pts[:, 1], pts[:, 2]]), pts, t, "t (s)", None
    grid = GridSpec.parse(args.grid)
    ws = workspace_map(robot, grid)
    if not ws.reachable.any():
        raise DeltaCompError(f"--grid {grid}: no grid point is reachable by the robot "
                             f"({grid.n_points} points tried); the paper's robot works near "
                             f"y_mm = -500")
    allp = ws.points.reshape(-1, 3)
    ok = ws.reachable.reshape(-1)
    cols = (list(POINT_COLUMNS) + ["reachable"],
            [allp[:, 0], allp[:, 1], allp[:, 2], np.where(ok, "true", "false")])
    return None, cols, allp[ok], None, "", ws


def _stat_columns(res, spec: bool):
    from ..tolerance import QUANTITIES

    # the order: mean, std, percentiles, max of the error length, then per direction;
    # the rest after them
    lv = [f"p{v:g}" for v in res.percentile_levels]
    names = ["mean_mm", "std_mm"] + [f"{p}_mm" for p in lv] + ["max_mm"]
    arrays = [res.mean[:, 3], res.std[:, 3]] + [res.percentiles[:, 3, j] for j in range(len(lv))]
    arrays += [res.max[:, 3]]
    for q, qn in enumerate(QUANTITIES[:3]):
        names += [f"{qn}_mean_mm", f"{qn}_std_mm"] + [f"{qn}_abs_{p}_mm" for p in lv] + [f"{qn}_abs_max_mm"]
        arrays += [res.mean[:, q], res.std[:, q]] + [res.percentiles[:, q, j] for j in range(len(lv))]
        arrays += [res.max[:, q]]
    names += ["rms_mm", "n_ok", "n_failed", "n_singular", "singular_fraction"]
    arrays += [res.rms, res.n_ok, res.n_failed, res.n_singular, res.n_singular / res.n_samples]
    if spec:
        r = res.reliability
        names += ["reliability", "reliability_lo", "reliability_hi"]
        arrays += [r.p, r.lo, r.hi]
    lin = res.linear
    names += ["linear_rms_mm", "linear_dx_std_mm", "linear_dy_std_mm", "linear_dz_std_mm", "linear_top_source"]
    top = np.argmax(np.nansum(lin.contributions, axis=1), axis=1)
    has = np.nansum(lin.contributions, axis=(1, 2)) > 0
    arrays += [lin.rms, lin.std[:, 0], lin.std[:, 1], lin.std[:, 2],
               np.where(has, np.array(res.shares.names, dtype=object)[top], "")]
    return names, arrays


def _sources_rows(res, tol):
    sh = res.shares
    order = sh.ranking()
    cols = ["rank", "source", "chain", "key", "distribution", "input_std_mm", "input_std_rad",
            "share_total", "share_x", "share_y", "share_z",
            "linear_share_total", "linear_share_x", "linear_share_y", "linear_share_z"]
    rows = []
    for rank, name in enumerate(order, 1):
        i = sh.names.index(name)
        t = getattr(tol, sh.sources[i])
        std = float(sh.input_std[i])
        unit = t.unit
        rows.append([rank, sh.sources[i], sh.chains[i] if sh.chains[i] else "", t.key, t.describe(),
                     std if unit == "mm" else "", std if unit == "rad" else "",
                     float(sh.mc[i, 3]), float(sh.mc[i, 0]), float(sh.mc[i, 1]), float(sh.mc[i, 2]),
                     float(sh.linear[i, 3]), float(sh.linear[i, 0]), float(sh.linear[i, 1]),
                     float(sh.linear[i, 2])])
    return cols, rows


def _summary(args, res, robot, tol, points_source: str) -> dict:
    from .. import __version__
    from ..tolerance import BLOCK_SIZE, QUANTITIES

    overall = {}
    for q, qn in enumerate(QUANTITIES):
        d = {"mean_mm": res.overall_mean[q], "std_mm": res.overall_std[q]}
        for j, lv in enumerate(res.percentile_levels):
            d[f"{'abs_' if q < 3 else ''}p{lv:g}_mm"] = res.overall_percentiles[q, j]
        d[f"{'abs_' if q < 3 else ''}max_mm"] = res.overall_max[q]
        overall[qn] = d
    overall["length"]["rms_mm"] = res.overall_rms
    rel = None
    if res.reliability is not None:
        r = res.reliability
        rel = {"spec_mm": r.spec_mm, "confidence": r.confidence, "interval": "Clopper-Pearson (exact)",
               "robot_points": {"within": int(r.within.sum()), "total": int(r.total.sum()),
                                "p": r.overall_p, "lo": r.overall_lo, "hi": r.overall_hi},
               "whole_path": {"description": "robots within spec at every point",
                              "within": r.path_within, "total": res.n_samples,
                              "p": r.path_p, "lo": r.path_lo, "hi": r.path_hi},
               "worst_point": {"index": int(np.argmin(r.p)), "p": float(np.min(r.p))}}
    sh = res.shares
    lin_rms_overall = float(np.sqrt(np.mean(res.linear.rms**2)))
    return {
        "command": "deltacomp tolerance", "version": __version__,
        "inputs": {"robot": args.robot, "robot_file": robot.to_dict(), "tolerances": args.tolerances,
                   "tolerance_file": tol.to_dict(), "samples": res.n_samples, "seed": res.seed,
                   "points": int(res.points.shape[0]), "points_from": points_source,
                   "spec_mm": args.spec_mm, "confidence": args.confidence,
                   "max_amplification_mm_per_mm": res.max_amplification},
        "overall": overall,
        "reliability": rel,
        "shares": {"method": "first-order Sobol indices, given-data (binning) estimator with ANOVA bias "
                             "correction; share_total is the index of the error vector",
                   "samples": sh.samples, "ranking": sh.ranking()[:8],
                   "by_source": sh.by_source("mc"), "linear_by_source": sh.by_source("linear"),
                   "sum_first_order": float(np.nansum(sh.mc[:, 3]))},
        "linear_model": {"rms_mm_over_points": lin_rms_overall, "monte_carlo_rms_mm": res.overall_rms},
        "failures": {"robot_points_not_reached": int(res.n_failed.sum()),
                     "description": "sampled robots that cannot reach a commanded pose; excluded from "
                                    "the error statistics, counted outside the spec"},
        "singular": {"max_amplification_mm_per_mm": res.max_amplification,
                     "robot_points_near_singular": int(res.n_singular.sum()),
                     "fraction": float(res.n_singular.sum() / (res.n_samples * res.points.shape[0])),
                     "points_with_near_singular_robots": int(np.count_nonzero(res.n_singular)),
                     "worst_point": {"index": int(np.argmax(res.n_singular)),
                                     "singular_fraction": float(res.n_singular.max() / res.n_samples)},
                     "description": "sampled robots whose reached pose is near a parallel (type-II) "
                                    "singularity: error amplification (tool mm per mm of driven-arm "
                                    "error) above max_amplification, or refused by the forward "
                                    "kinematics; excluded from the error statistics and the shares, "
                                    "counted outside the spec"},
        "accuracy": {"percentile_relative_accuracy": res.percentile_relative_accuracy,
                     "percentiles": "from a log-binned histogram: within the stated relative accuracy "
                                    "of the exact sample percentile (inverted-CDF definition)",
                     "moments_and_max": "exact (merged per block in block order)",
                     "std": "sample standard deviation (ddof = 1)", "block_size": BLOCK_SIZE},
        "run": res.run,
    }


def run_tolerance(args: argparse.Namespace) -> int:
    from ..tolerance import load_tolerances, run_monte_carlo
    from ._common import max_amplification

    if args.address and args.scheduler != "dask":
        raise DeltaCompError("--address needs --scheduler dask")
    limit = max_amplification(args)  # validated before anything is created
    robot = robot_from_args(args)
    tol = load_tolerances(args.tolerances)
    out = OutputDir(args.out, overwrite=args.overwrite)
    try:
        table, incols, pts, x, xlabel, ws = _points_from_args(args, robot)
        res = run_monte_carlo(
            robot, tol, pts, args.samples, seed=args.seed, spec_mm=args.spec_mm,
            confidence=args.confidence, percentiles=PERCENTILES, chunk_size=args.chunk_size,
            workers=args.workers, scheduler=args.scheduler, address=args.address,
            dask_timeout_s=args.dask_timeout_s, sobol_samples=args.sobol_samples,
            histogram_cells=args.histogram_mib * (1 << 20) // 8, progress=not args.quiet,
            max_amplification=limit)
        names, arrays = _stat_columns(res, args.spec_mm is not None)
        if ws is not None:
            ok = ws.reachable.reshape(-1)
            full = []
            for a in arrays:
                a = np.asarray(a)
                # unreachable grid points: empty text, NaN numbers (counts stay integers)
                f = np.full(ok.shape, "" if a.dtype.kind in "OiU" else np.nan,
                            dtype=object if a.dtype.kind in "OiU" else float)
                f[ok] = a
                full.append(f)
            arrays = full
        if incols is not None:
            names, arrays = incols[0] + names, incols[1] + arrays
        cols, rows = columns_from_arrays(table, names, arrays)
        write_csv(out.path / "points.csv", cols, rows)  # what it holds: summary.json, docs/tolerance.md
        scols, srows = _sources_rows(res, tol)
        write_csv(out.path / "sources.csv", scols, srows)
        src = (f"file {args.inp}" if args.inp else f"trajectory {args.trajectory} step {args.step_s} s"
               if args.trajectory else f"grid {ws.grid}")
        summary = _summary(args, res, robot, tol, src)
        if ws is not None:
            summary["grid"] = ws.summary()
        _write_json(out.path / "summary.json", summary)
        if not args.no_figures:
            _tolerance_figures(out.path, res, x, xlabel, ws, args.map_percentile)
        out.commit()
    except BaseException:
        out.abort()
        raise
    _report(args, res)
    return 0


def _report(args, res) -> None:
    if args.quiet:
        return
    L = res.overall_percentiles[3]
    msg = (f"{res.n_samples} robots x {res.points.shape[0]} points: error length p50 {L[0]:.4g}, "
           f"p95 {L[1]:.4g}, p99 {L[2]:.4g}, max {res.overall_max[3]:.4g} mm; "
           f"largest share {res.shares.ranking()[0]}")
    if res.reliability is not None:
        r = res.reliability
        msg += (f"; P(|dP| <= {r.spec_mm:g} mm) = {r.overall_p:.4f} "
                f"[{r.overall_lo:.4f}, {r.overall_hi:.4f}]")
    ns = int(res.n_singular.sum())
    if ns:
        msg += (f"; {ns} robot-points ({ns / (res.n_samples * res.points.shape[0]):.3%}) near a "
                f"parallel singularity (amplification > {res.max_amplification:g} mm/mm) left out")
    print(msg, file=sys.stderr)
    print(f"wrote {args.out}", file=sys.stderr)


def _tolerance_figures(path: Path, res, x, xlabel, ws, map_percentile) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from ..plotting import plot_accuracy_map, plot_error_histogram, plot_percentile_bands, plot_source_shares
    from ..workspace import AccuracyMap

    _save(plot_error_histogram(res), path / "error_histogram.png")
    _save(plot_source_shares(res), path / "sources.png")
    if ws is None:
        _save(plot_percentile_bands(res, x, xlabel=xlabel), path / "percentile_bands.png")
    else:
        am = AccuracyMap(workspace=ws, result=res)
        for k in range(ws.grid.shape[0]):
            _save(plot_accuracy_map(am, slice_index=k, percentile=map_percentile),
                  path / _slice_name("accuracy_map", ws.grid, k))


# --------------------------------------------------------------------------- workspace
def run_workspace(args: argparse.Namespace) -> int:
    from ..workspace import GridSpec, workspace_map
    from ._common import max_amplification

    limit = max_amplification(args)  # validated before anything is created
    robot = robot_from_args(args)
    grid = GridSpec.parse(args.grid)
    out = OutputDir(args.out, overwrite=args.overwrite)
    try:
        ws = workspace_map(robot, grid, max_amplification=limit)
        if not ws.reachable.any():
            raise DeltaCompError(f"--grid {grid}: no grid point is reachable by the robot "
                                 f"({grid.n_points} points tried)")
        p = ws.points.reshape(-1, 3)
        ok = ws.reachable.reshape(-1)
        reason = ws.reason.reshape(-1, 3)
        th = np.degrees(ws.theta.reshape(-1, 3))
        names = list(POINT_COLUMNS) + ["reachable", "reason1", "reason2", "reason3",
                                       "theta1_deg", "theta2_deg", "theta3_deg", "cond",
                                       "sigma_min_mm_per_rad", "sigma_max_mm_per_rad", "parallel", "serial",
                                       "amplification_mm_per_mm", "amplification_mm_per_rad",
                                       "near_singular", "parallel_signed"]
        arrays = [p[:, 0], p[:, 1], p[:, 2], np.where(ok, "true", "false"),
                  reason[:, 0], reason[:, 1], reason[:, 2], th[:, 0], th[:, 1], th[:, 2]]
        arrays += [getattr(ws, f).reshape(-1) for f in ("cond", "sigma_min", "sigma_max", "parallel", "serial")]
        ns = ws.near_singular.reshape(-1)
        arrays += [ws.amplification.length.reshape(-1), ws.amplification.joint.reshape(-1),
                   np.where(ok, np.where(ns, "true", "false"), ""),  # empty where unreachable
                   ws.parallel_signed.reshape(-1)]
        cols, rows = columns_from_arrays(None, names, arrays)
        write_csv(out.path / "grid.csv", cols, rows)
        summary = {"command": "deltacomp workspace", "robot": args.robot, "robot_file": robot.to_dict(),
                   "reason_codes": {str(k): v for k, v in REASONS.items()},
                   "cond": "condition number of dT/dtheta",
                   "parallel_signed": "determinant of the unit driven-arm directions, positive in the "
                                      "working assembly mode, negative in the other (reason 4), 0 at a "
                                      "type-II singularity; NaN where a chain cannot reach the point",
                   **ws.summary()}
        _write_json(out.path / "summary.json", summary)
        if not args.no_figures:
            import matplotlib

            matplotlib.use("Agg")
            from ..plotting import plot_amplification_map, plot_conditioning_map

            for k in range(grid.shape[0]):
                _save(plot_conditioning_map(ws, slice_index=k), out.path / _slice_name("conditioning_map", grid, k))
                _save(plot_amplification_map(ws, slice_index=k),
                      out.path / _slice_name("amplification_map", grid, k))
        out.commit()
    except BaseException:
        out.abort()
        raise
    s = ws.summary()
    print(f"{s['reachable']} of {s['points']} grid points reachable, {s['near_singular']} of them near "
          f"singular (error amplification > {limit:g} mm/mm); wrote {args.out}", file=sys.stderr)
    return 0
