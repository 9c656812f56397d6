"""``deltacomp ik``, ``fk`` and ``trajectory``."""

from __future__ import annotations

import argparse

import numpy as np

from ..io import columns_from_arrays, write_csv
from ..trajectory import paper_times, paper_trajectory
from ._common import (
    POINT_COLUMNS,
    SINGULAR_COLUMNS,
    THETA_COLUMNS,
    add_io_options,
    add_robot_option,
    add_singular_options,
    max_amplification,
    numpy_for_small_input,
    rows_amplification,
    warn_singular,
    read_angles,
    read_points,
    robot_from_args,
    unreachable_rows_error,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ik",
        help="inverse kinematics: tool points -> driving angles",
        description="Read x_mm,y_mm,z_mm and write theta1_deg,theta2_deg,theta3_deg (the commanded "
        "driving angles, elbow-outward branch). Other input columns pass through in order.",
    )
    add_robot_option(p, "paper")
    add_io_options(p, "points CSV with x_mm,y_mm,z_mm", "angles CSV")
    p.add_argument("--branch", choices=["outward", "inward"], default="outward",
                   help="elbow branch (default: outward, the paper's)")
    p.add_argument("--passive", action="store_true",
                   help="also write the passive angles theta{i}2_deg, theta{i}3_deg of each chain")
    p.add_argument("--allow-unreachable", action="store_true",
                   help="write NaN angles and a 'reachable' column instead of failing")
    add_singular_options(p, refuse=False)
    p.add_argument("--amplification", action="store_true",
                   help="also write amplification_mm_per_mm and singular (rows near a parallel "
                   "singularity are always named on stderr)")
    p.set_defaults(func=run_ik)

    p = sub.add_parser(
        "fk",
        help="forward kinematics: driving angles -> tool points",
        description="Read theta1_deg,theta2_deg,theta3_deg (commanded) and write x_mm,y_mm,z_mm of "
        "the robot's tool, with its errors. Other input columns pass through in order.",
    )
    add_robot_option(p, "paper")
    add_io_options(p, "angles CSV with theta1_deg,theta2_deg,theta3_deg", "points CSV")
    p.add_argument("--allow-unreachable", action="store_true",
                   help="write NaN points and a 'reachable' column instead of failing")
    p.set_defaults(func=run_fk)

    p = sub.add_parser("trajectory", help="write a built-in trajectory (t_s,x_mm,y_mm,z_mm)")
    p.add_argument("name", choices=["paper"], help="paper: the section 5 path, 0 to 3 s")
    p.add_argument("--step-s", type=float, default=0.1, help="time step in s (default 0.1)")
    p.add_argument("--duration-s", type=float, default=3.0, help="duration in s (default 3)")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="output CSV ('-' = stdout)")
    p.set_defaults(func=run_trajectory)
    register_frame(sub)


def run_ik(args: argparse.Namespace) -> int:
    robot = robot_from_args(args)
    table, pts = read_points(args.inp)
    numpy_for_small_input(len(pts))
    res = robot.solve_inverse(pts, branch=args.branch)
    if not args.allow_unreachable and not res.reachable.all():
        raise unreachable_rows_error(table, ~res.reachable, pts, res.reason, what="point")
    deg = np.degrees(res.theta)
    names, arrays = list(THETA_COLUMNS), [deg[:, 0], deg[:, 1], deg[:, 2]]
    if args.passive:
        for i in range(3):
            names += [f"theta{i + 1}2_deg", f"theta{i + 1}3_deg"]
            arrays += [np.degrees(res.theta2[:, i]), np.degrees(res.theta3[:, i])]
    if args.allow_unreachable:
        names.append("reachable")
        arrays.append(np.where(res.reachable, "true", "false"))
    limit = max_amplification(args)
    amp = rows_amplification(robot, pts, res.theta, res.reachable)
    if args.amplification:
        names += SINGULAR_COLUMNS
        arrays += [amp, np.where(amp > limit, "true", "false")]
    cols, rows = columns_from_arrays(table, names, arrays)
    write_csv(args.out, cols, rows)
    warn_singular(table, amp, limit)
    return 0


def run_fk(args: argparse.Namespace) -> int:
    robot = robot_from_args(args)
    table, theta = read_angles(args.inp)
    numpy_for_small_input(len(theta))
    res = robot.solve_forward(theta)
    if not args.allow_unreachable and not res.reachable.all():
        raise unreachable_rows_error(table, ~res.reachable, np.degrees(theta), res.reason,
                                     what="theta deg")
    names, arrays = list(POINT_COLUMNS), [res.points[:, k] for k in range(3)]
    if args.allow_unreachable:
        names.append("reachable")
        arrays.append(np.where(res.reachable, "true", "false"))
    cols, rows = columns_from_arrays(table, names, arrays)
    write_csv(args.out, cols, rows)
    return 0


def run_trajectory(args: argparse.Namespace) -> int:
    t = paper_times(args.step_s, args.duration_s)
    p = paper_trajectory(t)
    # Shang et al. 2019, section 5: x = 30 sin(120 deg t), y = -500 - 20 t, z = 30 - 30 cos(120 deg t)
    write_csv(args.out, ["t_s", *POINT_COLUMNS], [[float(t[k]), *map(float, p[k])] for k in range(len(t))])
    return 0


def register_frame(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("frame", help="draw the paper's frame and the robot (PNG and SVG)")
    add_robot_option(p, "paper")
    p.add_argument("--out", required=True, metavar="FILE.png", help="figure file (.png also writes .svg)")
    p.add_argument("--point-mm", nargs=3, type=float, default=[0.0, -500.0, 0.0],
                   metavar=("X", "Y", "Z"), help="tool position drawn (default 0 -500 0)")
    p.set_defaults(func=run_frame)


def run_frame(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from ..plotting import plot_frame, save_figure

    fig = plot_frame(robot_from_args(args), args.point_mm)
    for f in save_figure(fig, args.out):
        print(f"wrote {f}")
    return 0
