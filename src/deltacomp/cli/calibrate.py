"""``deltacomp calibrate`` (identify the errors from measurements), ``deltacomp calibrate plan``
(choose measurement poses) and ``deltacomp simulate-measurements`` (synthetic measurement files).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections import Counter

import numpy as np

from ..calibration import (
    DISTANCE_COLUMNS,
    LOSSES,
    POSITION_COLUMNS,
    InstrumentFrame,
    ProbeSetup,
    Workspace,
    calibrate,
    parameter_unit,
    plan_pairs,
    plan_poses,
    plan_probe,
    random_poses,
    resolve_names,
    simulate_distances,
    simulate_positions,
    simulate_probe,
)
from ..exceptions import DeltaCompError, InputFileError, ParameterError, UnreachableError
from ..robots import load_robot
from ..io import atomic_write_text, columns_from_arrays, read_csv, to_json, write_csv
from ._common import (
    THETA_COLUMNS,
    driving_columns,
    driving_from_file,
    driving_to_file,
    machine_points,
    paper_points,
    add_robot_option,
    add_singular_options,
    check_outputs,
    check_size,
    examples,
    number,
    whole,
    max_amplification,
    robot_from_args,
    rows_amplification,
)

PAIR_COLUMNS = DISTANCE_COLUMNS[:6]  # thetaA1_deg..thetaA3_deg, thetaB1_deg..thetaB3_deg


def _file_points(robot, pts):
    """Library points ``(n, 3)`` as the calibration files hold them: a linear Delta's in its
    robot file's frame (the printer's, Z up); a rotary robot's in the library's frame, as
    always (its calibration files do not follow a [frame])."""
    return pts if robot.family.name == "rotary" else machine_points(robot, pts)


def _columns(robot) -> dict[str, list[str]]:
    """The file columns of ``robot``'s family: its driving variables (``theta1_deg..`` or a linear
    Delta's ``carriage1_mm..``), the pairs (``thetaA1_deg..thetaB3_deg``, ``carriageA1_mm..``), the
    position and distance rows; the rotary family's are the module constants above."""
    from ..calibration import DistanceKind, PositionKind

    if robot.family.name == "rotary":
        return {"driving": list(THETA_COLUMNS), "pair": list(PAIR_COLUMNS), "position": list(POSITION_COLUMNS),
                "distance": list(DISTANCE_COLUMNS)}
    pos = list(PositionKind().columns_for(robot.family))
    dist = list(DistanceKind().columns_for(robot.family))
    return {"driving": driving_columns(robot), "pair": dist[:6], "position": pos, "distance": dist}

_FIT_HELP = (
    "parameters to fit, comma-separated: per-chain names (da_2), sources for all chains (da), dd, "
    "frame_tx..frame_rz, 'frame'; a linear Delta's: dendstop_2, dradius, darm, tilt_radial, dtool_z...; "
    "default: every identifiable parameter"
)


def _add_fit_options(p: argparse.ArgumentParser, *, required: bool) -> None:
    add_robot_option(p, "paper")
    p.add_argument("--in", dest="inp", action="append", required=required, metavar="MEAS.csv",
                   help="measurements: theta1_deg,theta2_deg,theta3_deg,x_mm,y_mm,z_mm[,sigma_mm] or "
                   "thetaA1_deg..thetaA3_deg,thetaB1_deg..thetaB3_deg,distance_mm[,sigma_mm], or probe "
                   "contacts theta1_deg,theta2_deg,theta3_deg[,surface][,sigma_mm]; a linear Delta's "
                   "(--robot printer or family = \"linear\") with its carriage positions carriage1_mm,"
                   "carriage2_mm,carriage3_mm (carriageA1_mm..carriageB3_mm for distances) and points "
                   "in its printer frame (Z up); repeat to combine files")
    p.add_argument("--out", required=required, metavar="CALIBRATED.toml",
                   help="calibrated robot file (same schema as --robot)")
    p.add_argument("--report", metavar="REPORT.json",
                   help="JSON report: estimates and standard errors, rank, condition number, "
                   "unidentifiable combinations, residuals, outliers")
    p.add_argument("--fit", metavar="NAMES", help=_FIT_HELP)
    p.add_argument("--frame", action="store_true",
                   help="also fit the rigid transform from the robot to the instrument frame")
    p.add_argument("--loss", choices=LOSSES, default="linear",
                   help="least-squares loss; soft_l1 or huber resist outliers (default linear)")
    p.add_argument("--bound", action="append", default=[], metavar="NAME_UNIT=LO:HI",
                   help="bound a fitted parameter, unit in the name: da_mm=-0.5:0.5, "
                   "dtheta_1_rad=-0.05:0.05, dalpha_deg=-1:1 (repeatable)")
    p.add_argument("--max-deviation-mm", type=number(lo=0, lo_open=True, unit="mm"), default=None,
                   help="reject rows farther than this from the start robot's prediction "
                   "(default a/4; a linear Delta's: its rod length / 4)")
    p.add_argument("--outlier-probability", type=number(lo=0, hi=1, lo_open=True, hi_open=True),
                   default=1e-4,
                   help="false-alarm probability per row of the outlier test (default 0.0001)")
    _add_probe_options(p)
    p.add_argument("--controller", metavar="CTRL",
                   help="probe files in the firmware's form x_mm,y_mm,z_mm[,surface][,sigma_mm] (commanded "
                   "trigger positions in CTRL's machine frame): CTRL (robot file or built-in, of the "
                   "robot's family) is the kinematics that commanded them; its inverse gives the angles "
                   "(a linear Delta's: the carriage positions)")
    p.add_argument("--probe-offset-mm", type=number(unit="mm"), default=0.0,
                   help="probe rows: the probe tip's distance below the tool point, mm (default 0; the "
                   "start value with --fit-probe-offset)")
    p.add_argument("--fit-probe-offset", action="store_true",
                   help="probe rows: fit the probe offset (probe_offset, mm) with the robot")
    p.add_argument("--level-bed", action="store_true",
                   help="probe rows: assume every probed surface is level (perpendicular to the robot's "
                   "vertical axis; a printer's bed trammed to its towers): its tilts surface_NAME_tilt_x, "
                   "_tilt_z are held at 0 rad and only its height is fitted")
    p.add_argument("--rank-rtol", type=number(lo=0, hi=1, lo_open=True, hi_open=True), default=None,
                   help="rank tolerance of the base set (default 1e-8; 3e-3 with probe rows and no position rows)")
    add_singular_options(p, refuse=False)
    p.add_argument("--compare-error-map", action="store_true",
                   help="add a 5-fold comparison of the error map with the calibrated model to the "
                   "report (position rows)")
    p.add_argument("--plot", metavar="FILE.png", help="residual and singular-value plot (.png also writes .svg)")


def _add_probe_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--surface-offset", action="append", default=[], metavar="NAME=MM",
                   help="probe rows: surface NAME (a gauge block) is MM mm above the bed, known: it "
                   "shares the bed's height and tilts (repeatable)")


def _parse_named_mm(items: list[str], option: str) -> dict[str, float]:
    """``NAME=MM`` items (comma-separated or repeated) as a dict; a bad item names ``option``."""
    out: dict[str, float] = {}
    for item in (i.strip() for chunk in items for i in chunk.split(",")):
        if not item:
            continue
        name, eq, val = item.partition("=")
        try:
            v = float(val)
        except ValueError:
            v = math.nan
        if not eq or not name.strip() or not math.isfinite(v):
            raise ParameterError(f"{option} {item!r}: expected NAME=MM with a finite number of mm, e.g. block=10.0")
        if name.strip() in out:
            raise ParameterError(f"{option} {item!r}: surface {name.strip()!r} given twice")
        out[name.strip()] = v
    return out


def _probe_setup(args: argparse.Namespace) -> ProbeSetup:
    try:
        return ProbeSetup.of(_parse_named_mm(args.surface_offset, "--surface-offset"),
                             probe_offset_mm=getattr(args, "probe_offset_mm", 0.0),
                             fit_probe_offset=getattr(args, "fit_probe_offset", False),
                             level=getattr(args, "level_bed", False))
    except ParameterError as exc:
        raise ParameterError(f"--surface-offset: {exc}") from None


def _add_plan_options(p: argparse.ArgumentParser) -> None:
    add_robot_option(p, "paper")
    p.add_argument("--n", type=whole(lo=1), help="number of poses (default 30), or of pairs with --pairs (default 60)")
    p.add_argument("--out", required=True, metavar="POSES.csv",
                   help="poses: pose,theta1_deg,theta2_deg,theta3_deg,x_nominal_mm,y_nominal_mm,z_nominal_mm; "
                   "with --pairs: pair,thetaA1_deg..thetaA3_deg,thetaB1_deg..thetaB3_deg,distance_nominal_mm "
                   "(a linear Delta: carriage1_mm.. and carriageA1_mm..; points in its printer frame)")
    p.add_argument("--pairs", action="store_true",
                   help="plan pairs of poses for distance measurements (ball bar, artefact) instead of "
                   "position measurements")
    p.add_argument("--probe", action="store_true",
                   help="plan probe points on a flat bed (and --surfaces, --surface-offset) instead of "
                   "position measurements; needs --bed-radius-mm")
    p.add_argument("--bed-radius-mm", type=number(lo=0, lo_open=True, unit="mm"), metavar="R",
                   help="with --probe: the probed disc's radius, mm")
    p.add_argument("--bed-y-mm", type=number(unit="mm"), metavar="Y",
                   help="with --probe: the bed's height in the robot frame, mm (default: the "
                   "workspace's lowest y; a linear Delta's bed z = 0)")
    p.add_argument("--bed-z-mm", type=number(unit="mm"), metavar="Z",
                   help="with --probe, a linear Delta: the bed's height, printer frame (Z up), mm (default 0)")
    p.add_argument("--surfaces", action="append", default=[], metavar="NAME=MM",
                   help="with --probe: other surfaces MM mm above the bed whose heights the fit "
                   "does not know (comma-separated or repeated)")
    _add_probe_options(p)
    p.add_argument("--bar-mm", type=number(lo=0, lo_open=True, unit="mm"), metavar="L",
                   help="with --pairs: the two tool positions of each pair are L mm apart (a bar of "
                   "fixed length); default: any distance")
    p.add_argument("--report", metavar="PLAN.json", help="JSON: conditioning of the plan and of random poses")
    p.add_argument("--criterion", choices=["D", "E"], default="D",
                   help="D: maximise log det of the information matrix (default); E: its smallest "
                   "singular value")
    p.add_argument("--fit", metavar="NAMES", help=_FIT_HELP)
    p.add_argument("--frame", action="store_true", help="plan for a fit with an instrument frame")
    p.add_argument("--candidates", type=whole(lo=1), default=2000, help="random candidate poses (default 2000)")
    p.add_argument("--random-sets", type=whole(lo=1), default=50,
                   help="random pose sets of the same size to compare with (default 50)")
    p.add_argument("--noise-mm", type=number(lo=0, lo_open=True, unit="mm"), default=0.01,
                   help="measurement noise for the predicted accuracy, mm (default 0.01)")
    p.add_argument("--seed", type=whole(lo=0), default=0, help="random seed (default 0)")
    _add_workspace_options(p)


def _add_workspace_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--radius-mm", type=number(lo=0, lo_open=True, unit="mm"),
                   help="workspace cylinder radius (default a/2; a linear Delta: min(0.8 R, 0.85 L - R))")
    p.add_argument("--y-min-mm", type=number(unit="mm"),
                   help="workspace lowest y (default -(c + 0.8 a + d); a linear Delta: its bed limit min_z, 0)")
    p.add_argument("--y-max-mm", type=number(unit="mm"),
                   help="workspace highest y (default -(c + d); a linear Delta: min_z + 0.4 L)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="identify the robot's errors from measured positions, distances or probe contacts; 'plan' chooses poses",
        description="deltacomp calibrate [--robot NOMINAL.toml] --in MEAS.csv --out CALIBRATED.toml "
        "[--report REPORT.json] [--fit NAMES] [--frame] [--loss linear|soft_l1|huber]: fit the "
        "identifiable error parameters by nonlinear least squares and write a robot file of the same "
        "schema. 'deltacomp calibrate plan --n 30 --out POSES.csv' chooses measurement poses. "
        "--robot (default paper) is the starting model. The summary and warnings go to stderr.",
        epilog=examples(
            "deltacomp calibrate plan --n 30 --out poses.csv",
            "deltacomp simulate-measurements --robot paper-table2 --poses poses.csv --out meas.csv",
            "deltacomp calibrate --in meas.csv --out calibrated.toml --report report.json",
            "deltacomp simulate-measurements --robot printer --probe --random 40 --out printer_probe.csv",
            "deltacomp calibrate --robot printer --in printer_probe.csv --out printer_calibrated.toml"),
    )
    _add_fit_options(p, required=False)
    p.set_defaults(func=run_fit, action="fit")
    actions = p.add_subparsers(dest="action", metavar="[plan|fit]")
    fp = actions.add_parser(
        "fit", help="the same as plain 'calibrate'",
        description="The same as plain 'deltacomp calibrate' (see its --help).",
        epilog=examples(
            "deltacomp simulate-measurements --robot paper-table2 --random 30 --out meas.csv",
            "deltacomp calibrate fit --in meas.csv --out calibrated.toml"))
    _add_fit_options(fp, required=False)
    _inherit_parent_values(fp, p)
    fp.set_defaults(func=run_fit)
    pp = actions.add_parser(
        "plan",
        help="choose well-conditioned measurement poses",
        description="Choose measurement poses inside the workspace that maximise the log det (D) or "
        "the smallest singular value (E) of the identification information matrix, and compare "
        "the conditioning with random poses of the same number. The summary goes to stderr.",
        epilog=examples("deltacomp calibrate plan --n 30 --out poses.csv --report plan.json",
                        "deltacomp calibrate plan --pairs --n 40 --bar-mm 100 --out pairs.csv",
                        "deltacomp calibrate plan --probe --bed-radius-mm 90 --n 30 --out probe_plan.csv",
                        "deltacomp calibrate plan --robot printer --probe --bed-radius-mm 70 --n 30 "
                        "--out printer_plan.csv"),
    )
    _add_plan_options(pp)
    _inherit_parent_values(pp, p)
    pp.set_defaults(func=run_plan)

    s = sub.add_parser(
        "simulate-measurements",
        help="synthetic measurement file of a robot: positions or distances with noise",
        description="Simulate what an instrument would measure on the robot --robot (the actual one, "
        "with its errors): tool positions at the poses of --poses (a CSV with theta1_deg.."
        "theta3_deg, e.g. from 'calibrate plan') or at --random N random poses, with normal noise "
        "per coordinate; or, with --distances N, distances between N random pairs of those poses. "
        "A request larger than 10^8 rows or than the available memory is refused before anything "
        "is computed; the summary goes to stderr.",
        epilog=examples(
            "deltacomp simulate-measurements --random 30 --out meas.csv",
            "deltacomp simulate-measurements --random 200 --distances 60 --noise-mm 0.005 --out bar.csv",
            "deltacomp simulate-measurements --probe --random 40 --bed-tilt-deg 0.1 0 --out probe.csv",
            "deltacomp simulate-measurements --robot printer --probe --random 40 --out printer_probe.csv"),
    )
    add_robot_option(s, "paper-table2")
    src = s.add_mutually_exclusive_group(required=True)
    src.add_argument("--poses", metavar="POSES.csv",
                     help="commanded poses (theta1_deg..theta3_deg), or pairs of poses "
                     "(thetaA1_deg..thetaB3_deg, e.g. from 'calibrate plan --pairs': distance rows); a "
                     "linear Delta's carriage1_mm.. and carriageA1_mm..")
    src.add_argument("--random", type=whole(lo=1), metavar="N", help="N random poses in the workspace")
    s.add_argument("--distances", type=whole(lo=1), metavar="PAIRS",
                   help="write distance rows between PAIRS random pairs of the poses instead of positions")
    s.add_argument("--probe", action="store_true",
                   help="write probe contacts (theta1_deg..theta3_deg,surface): the tool lowered onto a flat "
                   "bed at the lateral positions of the poses (or of --random N points on the bed disc) "
                   "until the probe triggers; noise is vertical. A linear Delta (a Delta printer): its "
                   "carriage positions at the triggers (carriage1_mm..carriage3_mm,surface), the bed at "
                   "z = 0 of the printer frame unless --bed-z-mm, tilted by --bed-tilt-xy-deg")
    s.add_argument("--bed-y-mm", type=number(unit="mm"), metavar="Y",
                   help="with --probe: the bed's height on the robot's axis, mm (default: the workspace's lowest y; "
                   "a linear Delta's bed z = 0)")
    s.add_argument("--bed-tilt-deg", type=number(lo=-10, hi=10, unit="deg"), nargs=2, default=[0.0, 0.0],
                   metavar=("TX", "TZ"), help="with --probe: the bed's tilts along x and z, deg (default 0 0)")
    s.add_argument("--bed-z-mm", type=number(unit="mm"), metavar="Z",
                   help="with --probe, a linear Delta: the bed's height, printer frame (Z up), mm (default 0)")
    s.add_argument("--bed-tilt-xy-deg", type=number(lo=-10, hi=10, unit="deg"), nargs=2, default=None,
                   metavar=("TX", "TY"), help="with --probe, a linear Delta: the bed's tilts, printer frame: "
                   "it rises tan(TX) mm per mm along +X and tan(TY) along +Y, deg (default 0 0)")
    s.add_argument("--bed-radius-mm", type=number(lo=0, lo_open=True, unit="mm"), metavar="R",
                   help="with --probe --random: the disc of the random points, mm (default the workspace radius)")
    s.add_argument("--surfaces", action="append", default=[], metavar="NAME=MM",
                   help="with --probe: the true heights above the bed of the other surfaces of --poses, mm")
    _add_probe_options(s)
    s.add_argument("--probe-offset-mm", type=number(unit="mm"), default=0.0,
                   help="with --probe: the probe tip's distance below the tool point, mm (default 0)")
    s.add_argument("--noise-mm", type=number(lo=0, unit="mm"), default=0.01,
                   help="normal noise sigma, mm (default 0.01)")
    s.add_argument("--outliers", type=number(lo=0, hi=1), default=0.0, metavar="FRACTION",
                   help="fraction of rows given a gross error (default 0)")
    s.add_argument("--outlier-mm", type=number(lo=0, unit="mm"), nargs=2, default=[2.0, 8.0],
                   metavar=("LO", "HI"), help="size range of the gross errors, mm (default 2 8)")
    s.add_argument("--frame-mm", type=number(unit="mm"), nargs=3, metavar=("TX", "TY", "TZ"),
                   help="instrument frame: where the robot's origin is, in instrument coordinates")
    s.add_argument("--frame-deg", type=number(unit="deg"), nargs=3, metavar=("RX", "RY", "RZ"),
                   help="instrument frame rotation, x-y-z Euler angles (extrinsic) in deg")
    s.add_argument("--no-sigma", action="store_true", help="do not write the sigma_mm column")
    s.add_argument("--seed", type=whole(lo=0), default=0, help="random seed (default 0)")
    s.add_argument("--out", required=True, metavar="MEAS.csv", help="measurement CSV ('-' = stdout)")
    _add_workspace_options(s)
    s.set_defaults(func=run_simulate)


# --------------------------------------------------------------------------- helpers
def _inherit_parent_values(sub: argparse.ArgumentParser, parent: argparse.ArgumentParser) -> None:
    """Options of ``sub`` that ``parent`` also has do not reset the parent's value when not given
    after the action word (``calibrate --robot R.toml plan`` keeps R.toml)."""
    shared = {a.dest for a in parent._actions} - {"help"}
    for action in sub._actions:
        if action.dest in shared:
            action.default = argparse.SUPPRESS


def _parse_bounds(items: list[str], robot=None) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for item in items:
        try:
            key, rng = item.split("=", 1)
            lo_s, hi_s = rng.split(":", 1)
            lo, hi = float(lo_s), float(hi_s)
        except ValueError:
            raise ParameterError(f"--bound {item!r}: expected NAME_UNIT=LO:HI, e.g. da_mm=-0.5:0.5") from None
        name, _, unit = key.strip().rpartition("_")
        if unit not in ("mm", "rad", "deg") or not name:
            raise ParameterError(f"--bound {item!r}: the name needs a unit suffix _mm, _rad or _deg (da_mm, dtheta_1_rad)")
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ParameterError(f"--bound {item!r}: key {key.strip()}: expected finite LO < HI, got "
                                 f"{lo_s.strip()}:{hi_s.strip()}")
        try:
            names = resolve_names([name], frame=True, family=robot) or []
        except ParameterError as exc:
            raise ParameterError(f"--bound {item!r}: key {key.strip()}: {exc}") from None
        units = {parameter_unit(n, family=robot) for n in names}
        want = units.pop() if len(units) == 1 else None
        if unit == "deg" and want == "rad":
            lo, hi = math.radians(lo), math.radians(hi)
        elif unit != want:
            raise ParameterError(f"--bound {item!r}: {name} is in {want}, not {unit}")
        out[name] = (lo, hi)
    return out


def _print(text: str) -> None:
    """A summary: on stderr (stdout carries only the data a command is asked for)."""
    print(text, file=sys.stderr)


def _workspace(args: argparse.Namespace, robot) -> Workspace:
    d = Workspace.default(robot)
    return Workspace(
        d.radius_mm if args.radius_mm is None else args.radius_mm,
        d.y_min_mm if args.y_min_mm is None else args.y_min_mm,
        d.y_max_mm if args.y_max_mm is None else args.y_max_mm,
    )


# --------------------------------------------------------------------------- calibrate
def run_fit(args: argparse.Namespace) -> int:
    if not args.inp or not args.out:
        missing = [o for o, v in (("--in", args.inp), ("--out", args.out)) if not v]
        raise DeltaCompError(
            f"the following arguments are required: {', '.join(missing)} "
            "(or use 'deltacomp calibrate plan ...' to plan poses)"
        )
    check_outputs(args.out, args.report, plot=args.plot)
    limit_x = max_amplification(args)  # checked before anything is computed
    robot = robot_from_args(args)
    bounds = _parse_bounds(args.bound, robot)
    setup = _probe_setup(args)
    meas = _read_measurement_files(args, robot)
    n_probe = meas.n_rows("probe")
    if not n_probe:
        given = [o for o, v in (("--surface-offset", args.surface_offset), ("--fit-probe-offset", args.fit_probe_offset),
                                ("--probe-offset-mm", args.probe_offset_mm != 0.0), ("--level-bed", args.level_bed))
                 if v]
        if given:
            raise ParameterError(f"{', '.join(given)}: apply to probe rows, and {', '.join(map(str, args.inp))} "
                                 "has none")
    else:
        meas = meas.with_options("probe", setup)
    try:
        res = calibrate(
            robot, meas, fit=args.fit, frame=args.frame, loss=args.loss, bounds=bounds,
            max_deviation_mm=args.max_deviation_mm, outlier_probability=args.outlier_probability,
            rtol=args.rank_rtol,
        )
    except DeltaCompError as exc:
        raise _name_culprit(exc, args) from None
    report = res.to_dict()
    report["near_singular"] = _near_singular_poses(res.robot, meas, limit_x)
    report["robot_in"] = str(args.robot)
    report["measurements"] = {"files": list(args.inp), "position_rows": meas.n_positions,
                              "distance_rows": meas.n_distances, "probe_rows": n_probe}
    if n_probe:
        b = meas.of("probe")
        report["probe"] = {"surfaces": dict(Counter(b.tags)), "surface_offsets_mm": dict(setup.surface_offsets),
                           "probe_offset_mm": setup.probe_offset_mm, "fit_probe_offset": setup.fit_probe_offset,
                           "level_bed": setup.level}
    if args.compare_error_map:
        from ..errormap import compare_with_model

        cmp = compare_with_model(robot, meas, calibrate_options={"fit": args.fit, "loss": args.loss},
                                 exclude=[o.index for o in res.outliers if o.kind == "position"])
        report["error_map_comparison"] = cmp.to_dict()
    fig = None
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        from ..plotting import plot_calibration

        fig = plot_calibration(res, measurements=meas)
    text = to_json(report)
    # everything computed: write
    res.robot.to_toml(args.out)
    written = [args.out]
    if args.report:
        atomic_write_text(args.report, text + "\n")
        written.append(args.report)
    if fig is not None:
        from ..plotting import save_figure

        written += [str(f) for f in save_figure(fig, args.plot)]
    print(res.summary(), file=sys.stderr)
    if robot.family.name != "rotary" and n_probe:
        for line in _printer_beds(res):
            print(line, file=sys.stderr)
    ns = report["near_singular"]
    if ns["count"]:
        print(f"warning: {ns['count']} measured pose(s) near a parallel singularity (error "
              f"amplification > {ns['max_amplification_mm_per_mm']:g} mm/mm on the calibrated robot): "
              + ", ".join(f"{p['where']} ({p['amplification_mm_per_mm']:.4g} mm/mm)"
                          for p in ns["first"]), file=sys.stderr)
    if args.compare_error_map:
        c = report["error_map_comparison"]
        print(f"error map vs model (5-fold, held-out rows): map RMS {c['map_rms_mm']:.4g} mm, "
              f"model RMS {c['model_rms_mm']:.4g} mm", file=sys.stderr)
    print("wrote " + ", ".join(written), file=sys.stderr)
    return 0


def _read_measurement_files(args: argparse.Namespace, robot=None):
    """The ``--in`` files, their driving columns those of ``robot``'s family (a linear Delta's
    ``carriage1_mm..``); a file of commanded probe positions (x_mm,y_mm,z_mm without driving
    columns) through ``--controller``'s inverse kinematics; position rows' points from the robot
    file's [frame] (a linear Delta's printer frame) to the library's."""
    from ..calibration import PROBE_KIND, Measurements, measurements_from_table
    from ..families import family_names, get_family

    rotary = robot is None or robot.family.name == "rotary"
    controller = load_robot(args.controller) if args.controller else None
    if controller is not None and robot is not None and controller.family is not robot.family:
        raise ParameterError(f"--controller {args.controller}: a {controller.family.name} Delta, but the robot "
                             f"{args.robot} is a {robot.family.name} Delta (the controller ran the robot's kind of "
                             "kinematics)")
    every_driving = [get_family(f).driving_columns for f in family_names()]
    parts, used = [], False
    for path in args.inp:
        table = read_csv(path)
        commanded = table.has(*PROBE_KIND.commanded_columns) and (
            not table.has(*THETA_COLUMNS) if rotary else not any(table.has(*c) for c in every_driving))
        if commanded:
            if controller is None:
                cols = ",".join(THETA_COLUMNS if rotary else driving_columns(robot))
                raise InputFileError(f"{table.source}: commanded probe positions (x_mm,y_mm,z_mm without "
                                     f"{cols}) need --controller CTRL, the kinematics that "
                                     "commanded them")
            parts.append(Measurements(rows=[PROBE_KIND.from_commanded_table(table, controller)]))
            used = True
        elif rotary:
            parts.append(measurements_from_table(table))
        else:
            m = measurements_from_table(table, robot.family)
            if not robot.frame.is_identity and m.n_rows("position"):
                # position rows are measured in the robot file's frame (a printer's Z-up frame)
                b = m.of("position")
                m = Measurements(rows=[b.kind.rows(b.theta[0], values=paper_points(robot, b.measured),
                                                   sigma=b.sigma, labels=b.labels)])
            parts.append(m)
    if controller is not None and not used:
        raise ParameterError("--controller: applies to probe files of commanded positions "
                             f"(x_mm,y_mm,z_mm without {'angles' if rotary else 'driving columns'}), and no "
                             "--in file is one")
    meas = parts[0]
    for m in parts[1:]:
        meas = meas.combined(m)
    return meas


def _name_culprit(exc: DeltaCompError, args: argparse.Namespace) -> DeltaCompError:
    """``exc`` with the option or the files at fault named when its message does not: a bound
    on a parameter that is not fitted names --bound, a fit the rows cannot support (too few
    rows) names the measurement files."""
    msg = str(exc)
    if msg.startswith("bound on "):
        return type(exc)(f"--bound: {msg}")
    if msg.startswith("surface offset "):
        return type(exc)(f"--surface-offset: {msg}")
    if not any(str(f) in msg for f in args.inp):
        return type(exc)(f"{', '.join(map(str, args.inp))}: {msg}")
    return exc


def _near_singular_poses(robot, meas, limit_x: float, *, listed: int = 5) -> dict:
    """The measured poses (every pose of every row, any kind) at which ``robot`` is near a
    parallel singularity: count and the first ``listed`` with their amplification."""
    th = meas.all_theta
    fw = robot.solve_forward(th)
    amp = np.full(len(th), np.inf)  # refused by the forward (reason 4): near singular
    ok = fw.reachable
    amp[ok] = rows_amplification(robot, fw.points, th, ok)[ok]
    labels = meas.pose_labels()
    bad = np.flatnonzero(amp > limit_x)
    return {
        "max_amplification_mm_per_mm": float(limit_x),
        "count": int(bad.size),
        "first": [{"where": labels[i], "amplification_mm_per_mm": float(amp[i])} for i in bad[:listed]],
    }


# --------------------------------------------------------------------------- plan
def run_plan(args: argparse.Namespace) -> int:
    if args.inp:
        raise ParameterError("--in belongs to 'calibrate' (fitting), not to 'calibrate plan'")
    check_outputs(args.out, args.report)
    robot = robot_from_args(args)
    n = args.n if args.n is not None else (60 if args.pairs else 30)
    if n < 1:
        raise ParameterError(f"--n must be positive, got {n}")
    if args.bar_mm is not None and not args.pairs:
        raise ParameterError("--bar-mm is the length of a bar between the two poses of a pair: use it with --pairs")
    probe_only = [o for o, v in (("--bed-radius-mm", args.bed_radius_mm), ("--bed-y-mm", args.bed_y_mm),
                                 ("--bed-z-mm", getattr(args, "bed_z_mm", None)),
                                 ("--surfaces", args.surfaces), ("--surface-offset", args.surface_offset))
                  if v not in (None, [])]
    if probe_only and not args.probe:
        raise ParameterError(f"{', '.join(probe_only)}: plan probe points, use with --probe")
    if args.probe and (args.pairs or args.frame):
        raise ParameterError("--probe plans probe points alone: without --pairs and --frame")
    common = dict(fit=args.fit, criterion=args.criterion, workspace=_workspace(args, robot),
                  n_candidates=args.candidates, n_random=args.random_sets, noise_mm=args.noise_mm,
                  seed=args.seed)
    if args.probe:
        if args.bed_radius_mm is None:
            raise ParameterError("--probe needs --bed-radius-mm (the radius of the bed disc to probe, mm)")
        setup = _probe_setup(args)
        surfaces = _parse_named_mm(args.surfaces, "--surfaces")
        clash = sorted(set(surfaces) & (set(dict(setup.surface_offsets)) | {setup.reference}))
        if clash:
            raise ParameterError(f"--surfaces: {', '.join(clash)} named by --surface-offset or the bed already")
        del common["workspace"]
        bed_y = _bed_height(args, robot)[0]
        plan = plan_probe(robot, n, bed_radius_mm=args.bed_radius_mm, bed_y_mm=bed_y, surfaces=surfaces,
                          setup=setup, **common)
        deg = driving_to_file(robot, plan.theta)
        pts = _file_points(robot, plan.points)
        rows = [[k + 1, *map(float, deg[k]), plan.surfaces[k], *map(float, pts[k])] for k in range(n)]
        header = ["pose", *_columns(robot)["driving"], "surface", "x_nominal_mm", "y_nominal_mm", "z_nominal_mm"]
        how = ("probe each surface at these points (lower the probe there until it triggers; record the "
               + ("angles)" if robot.family.name == "rotary" else "carriage positions)"))
        text = to_json({**plan.to_dict(), "surfaces": list(plan.surfaces)}) if args.report else None
        write_csv(args.out, header, rows)
        if text is not None:
            atomic_write_text(args.report, text + "\n")
        _print(f"{how}:\n" + plan.summary())
        return 0
    if args.pairs:
        if args.frame:
            raise ParameterError("--frame: distances do not depend on the instrument frame; plan pairs without it")
        plan = plan_pairs(robot, n, length_mm=args.bar_mm, **common)
        da, db = driving_to_file(robot, plan.theta_a), driving_to_file(robot, plan.theta_b)
        dist = plan.distance_mm
        rows = [[k + 1, *map(float, da[k]), *map(float, db[k]), float(dist[k])] for k in range(n)]
        header = ["pair", *_columns(robot)["pair"], "distance_nominal_mm"]
        how = "measure the distance between the tool positions of each pair of commanded poses"
    else:
        plan = plan_poses(robot, n, frame=args.frame, **common)
        deg = driving_to_file(robot, plan.theta)
        pts = _file_points(robot, plan.points)
        rows = [[k + 1, *map(float, deg[k]), *map(float, pts[k])] for k in range(n)]
        header = ["pose", *_columns(robot)["driving"], "x_nominal_mm", "y_nominal_mm", "z_nominal_mm"]
        how = "measure the tool at these commanded angles"
    text = to_json(plan.to_dict()) if args.report else None
    write_csv(args.out, header, rows)
    if text is not None:
        atomic_write_text(args.report, text + "\n")
    _print(f"{how}:\n" + plan.summary())
    return 0


# --------------------------------------------------------------------------- simulate
#: Peak memory per simulated row (bytes): candidate poses, the inverse and forward kinematics'
#: arrays, the rows as Python objects and the CSV text. Measured (peak RSS of --random 200000
#: less that of --random 10): 1,530 B per position row; 1,050 B per distance row
#: (--random 1000 --distances 200000); rounded up.
SIMULATE_BYTES_PER_ROW = 2000


def _random_pairs(rng: np.random.Generator, n: int, count: int) -> np.ndarray:
    """``(count, 2)`` indices of two different poses out of ``n``, each pair uniform among the
    ordered pairs of distinct poses (drawn at once, no loop over the pairs)."""
    a = rng.integers(0, n, size=count)
    b = rng.integers(0, n - 1, size=count)
    b = b + (b >= a)  # skip a: b is uniform over the n - 1 other poses
    return np.stack([a, b], axis=1)


@contextlib.contextmanager
def _poses_named(args: argparse.Namespace):
    """Prefix the library's row-naming refusal of unassemblable poses with the --poses file."""
    try:
        yield
    except UnreachableError as e:
        if not getattr(args, "poses", None):
            raise
        raise type(e)(f"{args.poses}: {e}", indices=e.indices, chains=e.chains, reasons=e.reasons,
                      count=e.count) from None


def run_simulate(args: argparse.Namespace) -> int:
    if args.outlier_mm[0] > args.outlier_mm[1]:
        raise ParameterError(f"--outlier-mm: expected LO <= HI, got {args.outlier_mm[0]:g} "
                             f"{args.outlier_mm[1]:g}")
    check_outputs(args.out)
    if args.probe:
        return _simulate_probe(args)
    probe_only = [o for o, v in (("--bed-y-mm", args.bed_y_mm), ("--bed-radius-mm", args.bed_radius_mm),
                                 ("--bed-z-mm", args.bed_z_mm), ("--bed-tilt-xy-deg", args.bed_tilt_xy_deg),
                                 ("--surfaces", args.surfaces), ("--surface-offset", args.surface_offset),
                                 ("--bed-tilt-deg", args.bed_tilt_deg != [0.0, 0.0]),
                                 ("--probe-offset-mm", args.probe_offset_mm != 0.0)) if v not in (None, [], False)]
    if probe_only:
        raise ParameterError(f"{', '.join(probe_only)}: simulate probe contacts, use with --probe")
    robot = robot_from_args(args)
    rng = np.random.default_rng(args.seed)
    table = None
    theta_pairs = None
    cols = _columns(robot)
    if args.poses:
        table = read_csv(args.poses)
        drv, pair = cols["driving"], cols["pair"]
        if not table.has(*drv) and table.has(*pair):  # pairs: distance rows
            if args.distances is not None:
                raise ParameterError(f"{args.poses} holds pairs of poses already; drop --distances")
            theta_pairs = driving_from_file(robot, table.floats(pair)).reshape(-1, 2, 3)
            theta = theta_pairs.reshape(-1, 3)
        elif table.has(*drv):
            theta = driving_from_file(robot, table.floats(drv))
        else:
            raise InputFileError(
                f"{table.source}: expected the pose columns {', '.join(drv)} or the pair "
                f"columns {', '.join(pair)}"
                + (f" of a {robot.family.name} Delta" if robot.family.name != "rotary" else "")
                + f"; the header has {table.columns}")
    else:
        # sized before anything is drawn (random_poses draws about 2 N candidate points)
        check_size(f"--random {args.random}", args.random, SIMULATE_BYTES_PER_ROW)
        theta = random_poses(robot.nominal(), args.random, rng, _workspace(args, robot))
    frame = None
    if args.frame_mm is not None or args.frame_deg is not None:
        frame = InstrumentFrame.from_euler_deg(args.frame_mm or [0, 0, 0], args.frame_deg or [0, 0, 0])
    what = f"robot {args.robot}, noise {args.noise_mm} mm per coordinate, seed {args.seed}"
    distances = args.distances is not None or theta_pairs is not None
    if distances:
        if frame is not None:
            raise ParameterError("--frame-mm/--frame-deg apply to positions; distances do not depend on a frame")
        if theta_pairs is None:
            if len(theta) < 2:
                raise ParameterError("--distances needs at least 2 poses to pair")
            check_size(f"--distances {args.distances}", args.distances, SIMULATE_BYTES_PER_ROW)
            pairs = _random_pairs(rng, len(theta), args.distances)
            theta_pairs = np.stack([theta[pairs[:, 0]], theta[pairs[:, 1]]], axis=1)
            table = None
        with _poses_named(args):
            sim = simulate_distances(robot, theta_pairs[:, 0], theta_pairs[:, 1], noise_mm=args.noise_mm,
                                     rng=rng, outlier_fraction=args.outliers, outlier_mm=tuple(args.outlier_mm))
        m = sim.measurements
        names = cols["distance"]
        arrays = [*driving_to_file(robot, m.theta_a).T, *driving_to_file(robot, m.theta_b).T, m.distance]
    else:
        with _poses_named(args):
            sim = simulate_positions(robot, theta, noise_mm=args.noise_mm, rng=rng,
                                     outlier_fraction=args.outliers, outlier_mm=tuple(args.outlier_mm),
                                     frame=frame)
        m = sim.measurements
        names = cols["position"]
        arrays = [*driving_to_file(robot, m.theta).T, *_file_points(robot, m.points).T]
    if not args.no_sigma and args.noise_mm > 0:
        names = names + ["sigma_mm"]
        arrays.append(m.distance_sigma if distances else m.sigma)
    cols, rows = columns_from_arrays(table, names, arrays)
    note = f"simulated {len(rows)} {'distance' if distances else 'position'} rows: {what}"
    if frame is not None:
        note += f"; instrument frame {args.frame_mm or [0, 0, 0]} mm, {args.frame_deg or [0, 0, 0]} deg"
    if sim.outlier_rows.size:
        note += "\noutlier data rows (1-based): " + " ".join(str(int(r) + 1) for r in sim.outlier_rows)
    write_csv(args.out, cols, rows)
    _print(note)
    return 0


def _printer_beds(res) -> list[str]:
    """Each fitted surface of a linear Delta's probe fit in the printer frame's words: its height
    at the centre and its slopes along +X and +Y (the parameters are the internal frame's:
    ``surface_S_tilt_x`` along +X, ``surface_S_tilt_z`` along internal +z, the printer's -Y)."""
    out = []
    names = {p.name for p in res.parameters}
    for name in sorted(n[len("surface_"):-len("_height")] for n in names
                       if n.startswith("surface_") and n.endswith("_height")):
        if f"surface_{name}_tilt_x" not in names or f"surface_{name}_tilt_z" not in names:
            continue
        h = res.parameter(f"surface_{name}_height").estimate
        sx = math.tan(res.parameter(f"surface_{name}_tilt_x").estimate)
        sy = -math.tan(res.parameter(f"surface_{name}_tilt_z").estimate)
        out.append(f"surface {name} (printer frame, Z up): z {h:+.4g} mm at the centre, rising "
                   f"{100 * sx:+.3g} % along +X and {100 * sy:+.3g} % along +Y (surface_{name}_height, "
                   f"surface_{name}_tilt_x, -surface_{name}_tilt_z)")
    return out


def _bed_height(args: argparse.Namespace, robot) -> tuple[float | None, float, float]:
    """The bed plane of ``--probe`` in the internal frame (Y up): its height on the axis (mm;
    None: the planner's default) and its tilts along x and z (rad). A rotary robot's from
    --bed-y-mm (and --bed-tilt-deg); a linear Delta's from the printer frame's --bed-z-mm
    (default 0: the bed is z = 0, never the bed limit min_z) and --bed-tilt-xy-deg, the
    internal-frame options refused with the printer's words."""
    z_mm, tilt_xy = getattr(args, "bed_z_mm", None), getattr(args, "bed_tilt_xy_deg", None)
    tilt = getattr(args, "bed_tilt_deg", [0.0, 0.0])
    if robot.family.name == "rotary":
        given = [o for o, v in (("--bed-z-mm", z_mm), ("--bed-tilt-xy-deg", tilt_xy)) if v is not None]
        if given:
            raise ParameterError(f"{', '.join(given)}: a linear Delta's bed (printer frame, Z up); a "
                                 "rotary robot's bed is --bed-y-mm, --bed-tilt-deg TX TZ")
        return args.bed_y_mm, *(math.radians(v) for v in tilt)
    given = [o for o, v in (("--bed-y-mm", args.bed_y_mm), ("--bed-tilt-deg", list(tilt) != [0.0, 0.0]))
             if v not in (None, False)]
    if given:
        raise ParameterError(f"{', '.join(given)}: the internal frame's words; a linear Delta's bed is "
                             "--bed-z-mm Z and --bed-tilt-xy-deg TX TY (printer frame, Z up; default: "
                             "the bed at z = 0, level)")
    tx_deg, ty_deg = tilt_xy or (0.0, 0.0)
    z0 = 0.0 if z_mm is None else float(z_mm)
    # three points of the plane z = z0 + X tan(tx) + Y tan(ty) of the robot file's frame, in
    # the internal frame: its height on the axis and its tilts along internal x and z
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    z = z0 + xy[:, 0] * math.tan(math.radians(tx_deg)) + xy[:, 1] * math.tan(math.radians(ty_deg))
    p = paper_points(robot, np.column_stack([xy, z]))
    nrm = np.cross(p[1] - p[0], p[2] - p[0])
    ax, az = -nrm[0] / nrm[1], -nrm[2] / nrm[1]   # y = h + ax x + az z
    h = float(p[0, 1] - ax * p[0, 0] - az * p[0, 2])
    return h, math.atan(ax), math.atan(az)


def _simulate_probe(args: argparse.Namespace) -> int:
    """``simulate-measurements --probe``: contacts of the robot's probe on flat surfaces."""
    for opt, v in (("--distances", args.distances), ("--frame-mm", args.frame_mm), ("--frame-deg", args.frame_deg)):
        if v is not None:
            raise ParameterError(f"{opt}: does not apply to probe contacts (--probe)")
    robot = robot_from_args(args)
    rng = np.random.default_rng(args.seed)
    setup = _probe_setup(args)
    heights = _parse_named_mm(args.surfaces, "--surfaces")
    ws = _workspace(args, robot)
    table = None
    if args.poses:
        table = read_csv(args.poses)
        drv = _columns(robot)["driving"]
        if not table.has(*drv):
            raise InputFileError(f"{table.source}: expected the pose columns {', '.join(drv)}"
                                 + (f" of a {robot.family.name} Delta" if robot.family.name != "rotary" else "")
                                 + f"; the header has {table.columns}")
        if (robot.frame.is_identity or robot.family.name == "rotary") and table.has("x_nominal_mm", "z_nominal_mm"):
            xz = table.floats(["x_nominal_mm", "z_nominal_mm"])
        elif table.has("x_nominal_mm", "y_nominal_mm", "z_nominal_mm"):  # the robot file's frame
            xz = paper_points(robot, table.floats(["x_nominal_mm", "y_nominal_mm", "z_nominal_mm"]))[:, [0, 2]]
        else:  # where the nominal robot (the controller) puts the tool
            xz = robot.nominal().forward(driving_from_file(robot, table.floats(drv)))[:, [0, 2]]
        if table.has("surface"):
            ci = table.columns.index("surface")
            tags = [row[ci].strip() for row in table.rows]
        else:
            tags = ["bed"] * len(table)
    else:
        check_size(f"--random {args.random}", args.random, SIMULATE_BYTES_PER_ROW)
        radius = ws.radius_mm if args.bed_radius_mm is None else args.bed_radius_mm
        r = radius * np.sqrt(rng.uniform(0.0, 1.0, args.random))
        phi = rng.uniform(0.0, 2.0 * np.pi, args.random)
        xz = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)
        tags = ["bed"] * args.random
    if robot.family.name == "rotary":
        _bed_height(args, robot)  # refuses the linear Delta's options
        y0 = ws.y_min_mm if args.bed_y_mm is None else args.bed_y_mm
        tx, tz = (math.radians(v) for v in args.bed_tilt_deg)
    else:
        y0, tx, tz = _bed_height(args, robot)
    planes = {"bed": (y0, tx, tz)}
    planes.update({name: (y0 + h, tx, tz) for name, h in heights.items()})
    unknown = sorted(set(tags) - set(planes) - set(dict(setup.surface_offsets)))
    if unknown:
        raise ParameterError(f"--surfaces: no height for the surface(s) {', '.join(unknown)} of "
                             f"{args.poses} (give NAME=MM above the bed, or --surface-offset)")
    with _poses_named(args):
        sim = simulate_probe(robot, xz, surface=tags, planes=planes, probe_offset_mm=args.probe_offset_mm,
                             noise_mm=args.noise_mm, rng=rng, outlier_fraction=args.outliers,
                             outlier_mm=tuple(args.outlier_mm), setup=setup)
    b = sim.measurements.of("probe")
    deg = driving_to_file(robot, b.theta[0])
    header = [*_columns(robot)["driving"], "surface"] + (["sigma_mm"] if not args.no_sigma and args.noise_mm > 0 else [])
    rows = [[*map(float, deg[k]), b.tags[k]] + ([float(b.sigma[k])] if len(header) == 5 else [])
            for k in range(len(b))]
    if robot.family.name == "rotary":
        bed = f"bed at y {y0:g} mm tilted {args.bed_tilt_deg[0]:g} {args.bed_tilt_deg[1]:g} deg"
    else:
        t = args.bed_tilt_xy_deg or (0.0, 0.0)
        bed = (f"bed at z {args.bed_z_mm or 0.0:g} mm (printer frame) tilted {t[0]:g} deg along X, "
               f"{t[1]:g} deg along Y")
    note = (f"simulated {len(rows)} probe contacts: robot {args.robot}, {bed}, probe offset {args.probe_offset_mm:g} mm, "
            f"noise {args.noise_mm} mm vertical, seed {args.seed}")
    if sim.outlier_rows.size:
        note += "\noutlier data rows (1-based): " + " ".join(str(int(r) + 1) for r in sim.outlier_rows)
    write_csv(args.out, header, rows)
    _print(note)
    return 0
