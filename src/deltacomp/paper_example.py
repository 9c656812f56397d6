"""The paper's numerical example (Shang et al., section 5) from one call.

:func:`run_paper_example` computes everything of section 5 for the paper's robot with Table 2's
errors on the section 5 trajectory: transfer coefficients (Figs. 6, 7), the total error under
each model and the fitted curves (Fig. 8), compensation with every predictor and with the
paper's fitted curves (Fig. 9), the tool positions before and after (Figs. 10, 11, Appendix A),
and where the tool of a robot that really has Table 2's errors goes when it is compensated with
the paper's model (the exact actual robot driven with the paper-compensated angles).
:func:`write_paper_outputs` writes the figures, the Appendix A tables, ``summary.json`` and a
self-contained ``report.html`` that sets the paper's published values beside ours. Both also say
how far the path stays from the parallel (type-II) singularities (:meth:`PaperExample.singularity`).

The paper's published Appendix A ships as package data (``deltacomp/data/appendix_a.csv``) and
is read by :func:`load_published_appendix_a`.
"""

from __future__ import annotations

import base64
import html
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .compensation import (
    PAPER_BASES,
    CompensationResult,
    ErrorFit,
    compensate,
    compensate_with_fit,
    fit_errors,
    published_paper_fit,
)
from .error_models import MODELS, parameter_names, position_error, transfer_coefficients
from .exceptions import DeltaCompError
from .geometry import DeltaRobot
from .io import OutputFolder, atomic_write_bytes, atomic_write_text, read_csv, write_csv, write_json
from .kinematics import DEFAULT_MAX_AMPLIFICATION, pose_amplification, solve_inverse
from .trajectory import paper_times, paper_trajectory
from .workspace import singular_sphere

__all__ = [
    "APPENDIX_COLUMNS",
    "PUBLISHED",
    "PublishedAppendixA",
    "PaperExample",
    "load_published_appendix_a",
    "run_paper_example",
    "write_paper_outputs",
    "OUTPUT_FILES",
]

#: Columns of Appendix A (ours and the published one).
APPENDIX_COLUMNS = [
    "t_s",
    "x_before_mm", "x_after_mm", "x_ideal_mm",
    "y_before_mm", "y_after_mm", "y_ideal_mm",
    "z_before_mm", "z_after_mm", "z_ideal_mm",
]

#: Values printed in the paper's section 5 (deg), for comparison.
PUBLISHED = {
    "theta_start_deg": 40.5,  # driving angle before compensation, t = 0 (Fig. 9 text)
    "theta_end_deg": 59.8,  # t = 3 s
    "theta_compensated_start_deg": 38.0,  # after compensation, t = 0
    "theta_compensated_end_deg": 57.4,  # t = 3 s
    "driving_error_term_deg": 1.1,  # "40.5 - 38 + 1.1 = 3.6"
    "compensation_value_deg": 3.6,
    "commanded_start_deg": 36.9,  # "40.5 - 3.6 = 36.9"
}

#: Files written by :func:`write_paper_outputs`, in order.
OUTPUT_FILES = tuple(
    [f"fig{k}.{ext}" for k in range(6, 12) for ext in ("png", "svg")]
    + ["appendix_a.csv", "appendix_a_exact.csv", "summary.json", "report.html"]
)

# labels of the commands whose exact outcome is reported
UNCOMP = "uncompensated (nominal inverse)"
PAPER_ITER = "paper model, iterative (ours, converged)"
PAPER_STEP1 = "paper model, first bias step only"
PAPER_FIT = "paper's route: published fitted curves, one step (the paper's Fig. 9)"
PAPER_REMARK = "paper's route minus the driving error 0.02 rad (the '3.6 deg' remark)"
LINEAR_ITER = "linear model, iterative"
EXACT_ITER = "exact model, iterative"
DIRECT = "direct (actual robot's own inverse)"


# --------------------------------------------------------------------------- published data
@dataclass(frozen=True)
class PublishedAppendixA:
    """The paper's Appendix A: tool displacement before and after compensation and the ideal.

    Attributes
    ----------
    t_s : ndarray, (31,), s
    before, after, ideal : ndarray, (31, 3), mm
    """

    t_s: NDArray[np.float64]
    before: NDArray[np.float64]
    after: NDArray[np.float64]
    ideal: NDArray[np.float64]

    @property
    def residual(self) -> NDArray[np.float64]:
        """Published residual after compensation, ``after - ideal`` (31, 3) mm."""
        return self.after - self.ideal


def load_published_appendix_a() -> PublishedAppendixA:
    """Read the published Appendix A shipped with the package (``deltacomp/data``)."""
    from importlib.resources import as_file, files

    res = files("deltacomp").joinpath("data", "appendix_a.csv")
    with as_file(res) as path:
        table = read_csv(path, required=APPENDIX_COLUMNS)
    a = table.floats(APPENDIX_COLUMNS)
    pick = lambda kind: a[:, [APPENDIX_COLUMNS.index(f"{d}_{kind}_mm") for d in "xyz"]]  # noqa: E731
    return PublishedAppendixA(a[:, 0], pick("before"), pick("after"), pick("ideal"))


# --------------------------------------------------------------------------- the example
def _stats(dev: NDArray[np.float64]) -> dict[str, object]:
    """Max |.| per direction, max and RMS of the 3-D length (mm)."""
    n = np.linalg.norm(dev, axis=-1)
    return {
        "max_abs_xyz_mm": [float(v) for v in np.max(np.abs(dev), axis=0)],
        "max_3d_mm": float(np.max(n)),
        "rms_3d_mm": float(np.sqrt(np.mean(n**2))),
    }


@dataclass(frozen=True)
class PaperExample:
    """Everything of section 5; see :func:`run_paper_example`. Arrays along the trajectory
    ``(n,)`` or ``(n, 3)``; lengths in mm, angles in rad.

    Attributes
    ----------
    robot : DeltaRobot
        The actual robot (the paper's with Table 2's errors).
    t_s : (n,) s;  ideal : (n, 3) mm
        Sample times and desired positions (the section 5 trajectory).
    theta_nominal : (n, 3) rad
        Nominal inverse (the uncompensated command).
    coefficients : dict model -> (n, 3, N_PARAMS)
        Transfer coefficients, models ``paper`` and ``linear``.
    errors : dict model -> (n, 3) mm
        Position error of the uncompensated command under ``paper``, ``linear``, ``exact``.
    compensation : dict predictor -> CompensationResult
        ``paper``, ``linear``, ``exact`` (iterative) and ``direct``.
    paper_first_step : CompensationResult
        The paper model's first bias step only (``max_iter=1``, flagged not converged).
    after_model : dict model -> (n, 3) mm
        Tool position under model m after compensating with m (the model as the robot).
    fit : ErrorFit
        Our least-squares fit with the paper's bases to the ``paper`` errors.
    published_fit : ErrorFit
        The paper's published fitted curves, compared with the ``paper`` errors.
    fit_route : CompensationResult
        The paper's route: nominal inverse of ``P - published fit(t)``.
    commands : dict label -> (n, 3) rad
        Commands whose exact outcome is reported.
    reached : dict label -> (n, 3) mm
        Where the exact actual robot puts its tool for each of :attr:`commands`.
    structural_error : (n, 3) mm
        The ``paper`` model's error without its driving-error part (eqs. 7, 9, 12).
    published : PublishedAppendixA
    """

    robot: DeltaRobot
    t_s: NDArray[np.float64]
    ideal: NDArray[np.float64]
    theta_nominal: NDArray[np.float64]
    coefficients: dict
    errors: dict
    compensation: dict
    paper_first_step: CompensationResult
    after_model: dict
    fit: ErrorFit
    published_fit: ErrorFit
    fit_route: CompensationResult
    commands: dict
    reached: dict
    structural_error: NDArray[np.float64]
    published: PublishedAppendixA

    # ---------------------------------------------------------------- derived numbers
    def summary(self) -> dict[str, dict[str, object]]:
        """The content of ``summary.json``: for each model (the model taken as the robot's
        behaviour and compensated with itself), the nominal driving angles ``theta_i1`` at the
        start and the end (per chain, deg), the compensated ones, and the error before and the
        residual after (max and RMS of the 3-D length over the trajectory, mm)."""
        out: dict[str, dict[str, object]] = {}
        nom = np.degrees(self.theta_nominal)
        for m in MODELS:
            c = self.compensation[m]
            comp = np.degrees(c.theta)
            eb = np.linalg.norm(self.errors[m], axis=-1)
            ra = np.linalg.norm(self.after_model[m] - self.ideal, axis=-1)
            out[m] = {
                "theta1_start_deg": [float(v) for v in nom[0]],
                "theta1_end_deg": [float(v) for v in nom[-1]],
                "theta1_compensated_start_deg": [float(v) for v in comp[0]],
                "theta1_compensated_end_deg": [float(v) for v in comp[-1]],
                "error_before_max_mm": float(eb.max()),
                "error_before_rms_mm": float(np.sqrt(np.mean(eb**2))),
                "residual_after_max_mm": float(ra.max()),
                "residual_after_rms_mm": float(np.sqrt(np.mean(ra**2))),
            }
        return out

    def to_dict(self) -> dict[str, object]:
        """The content of ``summary.json``: :meth:`summary` (one entry per model) and
        ``singularity`` (:meth:`singularity`)."""
        return {**self.summary(), "singularity": self.singularity()}

    def singularity(self, max_amplification: float = DEFAULT_MAX_AMPLIFICATION) -> dict[str, object]:
        """How far the path stays from the parallel (type-II) singularities of the nominal robot
        (the ``singularity`` entry of ``summary.json``).

        Returns
        -------
        dict
            ``max_amplification_mm_per_mm`` (and its time ``..._at_t_s``, and the smallest
            value): :func:`deltacomp.kinematics.amplification` along the path, mm of tool per mm
            of driven-arm error; ``max_joint_amplification_mm_per_rad``; ``near_singular_points``
            (above ``max_amplification``). For a robot with ``r1 = r2``
            (:func:`deltacomp.workspace.singular_sphere`): the sphere, the smallest distance
            ``| |p - centre| - radius |`` of the path points from it (mm) and when, whether every
            point is inside it, the radius of the circle it cuts at the path's highest and lowest
            y (mm), and ``threshold_distance_from_sphere_mm``: going from the closest path point
            straight toward the sphere (0.01 mm steps), how far from the sphere the amplification
            first exceeds ``max_amplification``. ``meaning``: one sentence for a user.
        """
        nominal = self.robot.nominal()
        ch = nominal.chains()
        P, t = self.ideal, self.t_s
        amp = pose_amplification(P, self.theta_nominal, ch)
        k = int(np.argmax(amp.length))
        out: dict[str, object] = {
            "robot": "nominal (the paper's geometry, without Table 2's errors)",
            "max_amplification_mm_per_mm": float(amp.length[k]),
            "max_amplification_at_t_s": float(np.round(t[k], 12)),
            "min_amplification_mm_per_mm": float(amp.length.min()),
            "max_joint_amplification_mm_per_rad": float(amp.joint.max()),
            "near_singular_threshold_mm_per_mm": float(max_amplification),
            "near_singular_points": int(np.sum(amp.length > max_amplification)),
            "path_max_axis_distance_mm": float(np.hypot(P[:, 0], P[:, 2]).max()),
            "singular_sphere": None,
        }
        sph = singular_sphere(nominal)
        if sph is None:
            out["meaning"] = (
                f"Along the path a 1 mm error of a driven arm moves the tool at most "
                f"{amp.length[k]:.3g} mm (near singular above {max_amplification:g}); the robot has "
                "no common singular sphere (r1 != r2), see deltacomp workspace for its singular poses.")
            return out
        centre, radius = sph
        to_c = np.linalg.norm(P - centre, axis=-1)
        dist = np.abs(to_c - radius)
        j = int(np.argmin(dist))
        ys = np.array([P[:, 1].max(), P[:, 1].min()])
        circle = [float(np.sqrt(max(radius**2 - (y - centre[1]) ** 2, 0.0))) for y in ys]
        # from the closest point straight toward the sphere
        u = (P[j] - centre) / to_c[j] * (1.0 if to_c[j] < radius else -1.0)
        steps = np.arange(0.0, dist[j] + 1e-9, 0.01)
        ray = P[j] + steps[:, None] * u
        inv = solve_inverse(ray, ch)
        ok = inv.reachable
        ray_amp = np.full(len(ray), np.inf)
        ray_amp[ok] = pose_amplification(ray[ok], inv.theta[ok], ch).length
        over = np.flatnonzero(~(ray_amp <= max_amplification))
        thr = float(dist[j] - steps[over[0]]) if over.size else 0.0
        out.update({
            "singular_sphere": {
                "centre_mm": [float(v) for v in centre], "radius_mm": radius,
                "applies": "r1 = r2 on every chain: a vertical driving arm puts its chain's sphere "
                           "centre at (0, -a - d, 0), so where two arms are vertical at once two "
                           "spheres coincide (a parallel, type-II singularity) on this sphere"},
            "min_distance_to_singular_sphere_mm": float(dist[j]),
            "min_distance_at_t_s": float(np.round(t[j], 12)),
            "path_inside_sphere": bool(np.all(to_c < radius)),
            "sphere_circle_at_path_heights": {"y_mm": [float(v) for v in ys], "radius_mm": circle},
            "threshold_distance_from_sphere_mm": thr,
        })
        out["meaning"] = (
            f"The path stays {dist[j]:.1f} mm {'inside' if to_c[j] < radius else 'outside'} the "
            f"singular sphere |p - ({centre[0]:g}, {centre[1]:g}, {centre[2]:g})| = {radius:g} mm "
            f"(closest at t = {t[j]:.1f} s) and a 1 mm driven-arm error moves its tool at most "
            f"{amp.length[k]:.3g} mm (near singular: above {max_amplification:g} mm/mm). For a "
            f"working volume that sphere is the limit to keep clear of: it cuts the planes "
            f"y = {ys[0]:g} and {ys[1]:g} mm in circles of radius {circle[0]:.0f} and {circle[1]:.0f} "
            f"mm around the Y axis and closes at y = {centre[1] - radius:g} mm; approaching it the "
            f"amplification grows without bound (from the closest path point it passes "
            f"{max_amplification:g} mm/mm {thr:.1f} mm before the sphere). How wide that band is "
            "depends on the direction, and only parts of the sphere are singular: deltacomp "
            "workspace maps both.")
        return out

    def reached_stats(self) -> dict[str, dict[str, object]]:
        """:func:`_stats` of ``reached - ideal`` for every command label."""
        return {k: _stats(v - self.ideal) for k, v in self.reached.items()}

    def published_checks(self) -> dict[str, float]:
        """How the published Appendix A relates to our computation (mm): its ideal vs the
        trajectory, its 'before' vs ideal + published fit and vs the paper model, its 'after'
        vs ideal minus the paper model's structural (non-driving) error."""
        pub = self.published
        fit = self.published_fit.evaluate(pub.t_s)
        return {
            "ideal_vs_trajectory_max_mm": float(np.abs(pub.ideal - self.ideal).max()),
            "before_vs_ideal_plus_fit_max_mm": float(np.abs(pub.before - (pub.ideal + fit)).max()),
            "before_vs_paper_model_max_x_mm": float(np.abs(pub.before - self.ideal - self.errors["paper"])[:, 0].max()),
            "before_vs_paper_model_max_y_mm": float(np.abs(pub.before - self.ideal - self.errors["paper"])[:, 1].max()),
            "before_vs_paper_model_max_z_mm": float(np.abs(pub.before - self.ideal - self.errors["paper"])[:, 2].max()),
            "after_vs_ideal_minus_structural_max_mm": float(
                np.abs(pub.after - (pub.ideal - self.structural_error)).max()
            ),
        }

    def appendix_table(self, kind: str) -> tuple[list[str], list[list[float]]]:
        """Appendix A computed ``'paper'``'s way (the paper model as the robot, compensated with
        it) or under the ``'exact'`` model (the actual robot, compensated exactly)."""
        if kind == "paper":
            before = self.ideal + self.errors["paper"]
            after = self.after_model["paper"]
        elif kind == "exact":
            before = self.reached[UNCOMP]
            after = self.reached[EXACT_ITER]
        else:
            raise DeltaCompError(f"appendix_table: kind must be 'paper' or 'exact', got {kind!r}")
        rows = []
        for k in range(len(self.t_s)):
            row = [float(np.round(self.t_s[k], 12))]
            for q in range(3):
                row += [float(before[k, q]), float(after[k, q]), float(self.ideal[k, q])]
            rows.append(row)
        return list(APPENDIX_COLUMNS), rows


def run_paper_example(robot: DeltaRobot | None = None, *, step_s: float = 0.1) -> PaperExample:
    """Compute section 5 (default: :meth:`DeltaRobot.paper_table2`, t = 0..3 s every 0.1 s).

    Every compensation must converge (default tolerance 1e-9 mm); a failure raises naming the
    point.
    """
    robot = robot or DeltaRobot.paper_table2()
    t = paper_times(step_s)
    P = paper_trajectory(t)
    coefficients = {m: transfer_coefficients(robot, P, m) for m in ("paper", "linear")}
    errors = {m: position_error(robot, P, m) for m in MODELS}
    comp = {m: compensate(robot, P, m) for m in MODELS + ("direct",)}
    first = compensate(robot, P, "paper", max_iter=1, on_failure="report")
    after_model = {
        m: comp[m].target + position_error(robot, comp[m].target, m) for m in MODELS
    }
    fit = fit_errors(t, errors["paper"], PAPER_BASES,
                     label="our least-squares fit (paper's bases) to the paper model")
    pub_fit = published_paper_fit().with_data(t, errors["paper"])
    fit_route = compensate_with_fit(robot, P, t, pub_fit)
    dtheta = np.asarray(robot.errors.dtheta)
    commands = {
        UNCOMP: comp["exact"].theta_nominal,
        PAPER_ITER: comp["paper"].theta,
        PAPER_STEP1: first.theta,
        PAPER_FIT: fit_route.theta,
        PAPER_REMARK: fit_route.theta - dtheta,
        LINEAR_ITER: comp["linear"].theta,
        EXACT_ITER: comp["exact"].theta,
        DIRECT: comp["direct"].theta,
    }
    reached = {}
    for label, th in commands.items():
        fw = robot.solve_forward(th)
        fw.raise_if_unreachable(th)
        reached[label] = fw.points
    K = coefficients["paper"]
    drive = np.array([n.startswith("dtheta_") for n in parameter_names()])
    ev = robot.errors.as_vector()
    structural = K[..., ~drive] @ ev[~drive]
    return PaperExample(
        robot=robot, t_s=t, ideal=P, theta_nominal=comp["exact"].theta_nominal,
        coefficients=coefficients, errors=errors, compensation=comp, paper_first_step=first,
        after_model=after_model, fit=fit, published_fit=pub_fit, fit_route=fit_route,
        commands=commands, reached=reached, structural_error=structural,
        published=load_published_appendix_a(),
    )


# --------------------------------------------------------------------------- figures
def _figures(ex: PaperExample) -> dict[str, object]:
    """The six figures as matplotlib Figures (no pyplot, no display)."""
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3-D projection)

    from .plotting import (
        plot_displacement,
        plot_driving_angles,
        plot_total_error,
        plot_trajectory_3d,
        plot_transfer_coefficients,
    )

    t = ex.t_s
    pub = ex.published
    figs: dict[str, object] = {}
    figs["fig6"] = plot_transfer_coefficients(t, ex.coefficients, "da", fig=Figure(figsize=(7, 8)))
    figs["fig7"] = plot_transfer_coefficients(t, ex.coefficients, "dtheta", fig=Figure(figsize=(7, 8)))
    figs["fig8"] = plot_total_error(
        t, ex.errors,
        fits={"paper's published fit": ex.published_fit.evaluate(t),
              "our fit, paper's bases": ex.fit.evaluate(t)},
        fig=Figure(figsize=(7, 8)),
    )
    figs["fig9"] = plot_driving_angles(
        t, ex.theta_nominal,
        {"after: exact model (= direct)": ex.commands[EXACT_ITER],
         "after: paper model, iterative": ex.commands[PAPER_ITER],
         "after: paper's fitted curves, one step": ex.commands[PAPER_FIT]},
        markers={"published before: 40.5 / 59.8 deg": ([0.0, 3.0], [40.5, 59.8]),
                 "published after: 38 / 57.4 deg": ([0.0, 3.0], [38.0, 57.4])},
        fig=Figure(figsize=(7, 8)),
    )
    curves = {
        "before: actual robot, nominal command": ex.reached[UNCOMP],
        "after: actual robot, paper-model compensation": ex.reached[PAPER_ITER],
        "after: actual robot, paper's fitted curves": ex.reached[PAPER_FIT],
        "after: actual robot, exact compensation": ex.reached[EXACT_ITER],
    }
    figs["fig10"] = plot_displacement(
        t, ex.ideal, curves,
        markers={"Appendix A before (published)": (pub.t_s, pub.before),
                 "Appendix A after (published)": (pub.t_s, pub.after)},
        fig=Figure(figsize=(13, 7)),
    )
    f11 = Figure(figsize=(8, 7))
    ax = f11.add_subplot(projection="3d")
    figs["fig11"] = plot_trajectory_3d(
        ex.ideal, curves,
        markers={"Appendix A before (published)": pub.before,
                 "Appendix A after (published)": pub.after},
        ax=ax,
    )
    return figs


# --------------------------------------------------------------------------- report
def _f(v: float, nd: int = 2) -> str:
    return f"{v:.{nd}f}"


def _g(v: float) -> str:
    return f"{v:.2g}"


def _chains(deg, nd: int = 2) -> str:
    return " / ".join(_f(v, nd) for v in deg)


def _table(head: list[str], rows: list[list[str]], cls: str = "") -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


_CSS = """
body{font-family:system-ui,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;line-height:1.45;color:#222}
table{border-collapse:collapse;margin:.8em 0;font-size:.9em}
th,td{border:1px solid #bbb;padding:.25em .55em;text-align:right}
th{background:#eee} td:first-child,th:first-child{text-align:left}
.box{background:#f4f7fb;border-left:4px solid #36c;padding:.6em 1em;margin:1em 0}
figure{margin:1.5em 0} figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.9em;color:#444} code{background:#f3f3f3;padding:0 .2em}
.small{font-size:.8em}
"""


def _report_html(ex: PaperExample, pngs: dict[str, bytes]) -> str:
    from . import __version__

    P0 = PUBLISHED
    s = ex.summary()
    st = ex.reached_stats()
    chk = ex.published_checks()
    pub = ex.published
    pub_res = _stats(pub.residual)
    nom = np.degrees(ex.theta_nominal)
    deg = {k: np.degrees(v) for k, v in ex.commands.items()}
    e = {m: ex.errors[m] for m in MODELS}
    it = {m: int(ex.compensation[m].iterations.max()) for m in MODELS}
    res_model = {m: float(np.linalg.norm(ex.after_model[m] - ex.ideal, axis=-1).max()) for m in MODELS}
    dth_deg = float(np.degrees(ex.robot.errors.dtheta[0]))
    dalpha = float(ex.robot.errors.dalpha[0])
    zmax = float(ex.ideal[:, 2].max())
    k15 = int(np.argmin(np.abs(ex.t_s - 1.5)))
    r_uncomp, r_pit, r_fit, r_rem = (st[k] for k in (UNCOMP, PAPER_ITER, PAPER_FIT, PAPER_REMARK))
    dev0 = {k: ex.reached[k][0] - ex.ideal[0] for k in (UNCOMP, PAPER_ITER, PAPER_FIT, PAPER_REMARK)}
    gap_direct_exact = float(np.linalg.norm(ex.reached[EXACT_ITER] - ex.reached[DIRECT], axis=-1).max())

    fit_gap0 = float(np.abs(deg[PAPER_FIT][0] - P0["theta_compensated_start_deg"]).max())
    fit_gap0_c2 = abs(float(deg[PAPER_FIT][0, 1]) - P0["theta_compensated_start_deg"])
    fit_gap3_c2 = abs(float(deg[PAPER_FIT][-1, 1]) - P0["theta_compensated_end_deg"])
    step_gap = max(abs(float(deg[PAPER_STEP1][0, 0]) - P0["theta_compensated_start_deg"]),
                   abs(float(deg[PAPER_STEP1][-1, 0]) - P0["theta_compensated_end_deg"]))
    true_corr0 = float(nom[0, 0] - deg[EXACT_ITER][0, 0])
    names = parameter_names()
    ev = ex.robot.errors.as_vector()
    da_cols = np.array([n.startswith("dalpha_") for n in names])
    dalpha_x15 = float(ex.coefficients["paper"][k15, 0, da_cols] @ ev[da_cols])
    only_dalpha = ex.robot.nominal().with_errors(dalpha=ex.robot.errors.dalpha)
    dalpha_x15_exact = float(position_error(only_dalpha, ex.ideal[k15], "exact")[0])
    drive_y0 = float(3 * ex.robot.a * np.cos(ex.theta_nominal[0, 0]) * ex.robot.errors.dtheta[0])

    parts: list[str] = []
    add = parts.append
    add(f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>deltacomp: the "
        f"paper's numerical example (section 5)</title><style>{_CSS}</style></head><body>")
    add("<h1>Shang et al. (2019), section 5, recomputed</h1>")
    add(f"<p>Generated by <code>deltacomp paper</code> (deltacomp {html.escape(__version__)}). "
        "Robot: r1 = r2 = a = 200 mm, c = 400 mm, d = 0, alpha = 0/120/240 deg, with Table 2's "
        "errors (0.02 mm or 0.02 rad on every source of every chain). Trajectory: x = 30 sin(120 deg t), "
        "y = -500 - 20 t, z = 30 - 30 cos(120 deg t) mm, t = 0..3 s every "
        f"{_f(ex.t_s[1] - ex.t_s[0], 2)} s ({len(ex.t_s)} points). Three error models: "
        "<b>paper</b> (eqs. 7-13 as published: each chain's open-loop derivative, summed over the "
        "chains), <b>linear</b> (first order of the closed loop) and <b>exact</b> (forward "
        "kinematics of the actual robot driven with the nominal inverse). The exact model is the "
        "robot's true behaviour in this setting.</p>")

    # ---- the answer
    add("<div class='box'><h2>If a robot really has Table 2's errors and is compensated with the "
        "paper's model, where does its tool go?</h2>")
    add(f"<p>Not onto the path. Driving the exact actual robot with the angles the paper's model "
        f"prescribes, the tool misses the desired point by up to <b>{_f(r_pit['max_3d_mm'])} mm</b> "
        f"(RMS {_f(r_pit['rms_3d_mm'])} mm) with our converged paper-model compensation, and by up to "
        f"<b>{_f(r_fit['max_3d_mm'])} mm</b> (RMS {_f(r_fit['rms_3d_mm'])} mm) with the paper's own "
        f"route (the published fitted curves, one step, Fig. 9's angles). Uncompensated, it misses by "
        f"up to {_f(r_uncomp['max_3d_mm'])} mm (RMS {_f(r_uncomp['rms_3d_mm'])} mm): compensating "
        "with the paper's model makes this robot <b>less</b> accurate. At t = 0 the uncompensated "
        f"tool is {_f(-dev0[UNCOMP][1])} mm below the target; after the paper's compensation it is "
        f"{_f(dev0[PAPER_ITER][1])} mm (converged model) or {_f(dev0[PAPER_FIT][1])} mm (fitted "
        "curves) <i>above</i> it: the paper model predicts "
        f"dy = {_f(e['paper'][0, 1])} mm where the robot really errs by {_f(e['exact'][0, 1])} mm, so "
        "the bias overshoots by the difference. Following the '3.6 deg' remark as well (command a "
        f"further {_f(dth_deg)} deg lower) gives up to {_f(r_rem['max_3d_mm'])} mm "
        f"({_f(dev0[PAPER_REMARK][1])} mm above at t = 0).</p>")
    add(f"<p>Compensated with the exact model (or the actual robot's own inverse, <code>direct</code>) "
        f"the tool reaches every point to {_g(st[EXACT_ITER]['max_3d_mm'])} mm in at most "
        f"{it['exact']} iterations; <code>direct</code> and iterative <code>exact</code> agree to "
        f"{_g(gap_direct_exact)} mm.</p></div>")

    # ---- published vs ours
    add("<h2>Published values beside ours</h2>")
    rows = [
        ["Driving angle before compensation, t = 0 (deg)", _f(P0["theta_start_deg"], 1),
         _chains(nom[0]), "Same; the paper rounds to 0.1 deg."],
        ["Driving angle before compensation, t = 3 s (deg)", _f(P0["theta_end_deg"], 1),
         _chains(nom[-1]), "Same."],
        ["After compensation, t = 0 (deg): paper's route (fitted curves, one step)",
         _f(P0["theta_compensated_start_deg"], 1), _chains(deg[PAPER_FIT][0]),
         f"Reproduced within {_f(fit_gap0)} deg (chain 2: {_f(fit_gap0_c2)} deg); the chains "
         "differ because the fitted curves are not the model (see below)."],
        ["After compensation, t = 3 s (deg): paper's route", _f(P0["theta_compensated_end_deg"], 1),
         _chains(deg[PAPER_FIT][-1]), f"Chain 2 within {_f(fit_gap3_c2)} deg."],
        ["After, t = 0 / 3 s (deg): paper model, first bias step", "38 / 57.4",
         f"{_chains(deg[PAPER_STEP1][0])}<br>{_chains(deg[PAPER_STEP1][-1])}",
         f"One step with the model itself: within {_f(step_gap)} deg of the published values."],
        ["After, t = 0 / 3 s (deg): paper model, iterated to 1e-9 mm", "38 / 57.4",
         f"{_chains(deg[PAPER_ITER][0])}<br>{_chains(deg[PAPER_ITER][-1])}",
         f"The paper stops after one step; iterating its model ({it['paper']} iterations) moves "
         f"the command {_f(deg[PAPER_STEP1][0, 0] - deg[PAPER_ITER][0, 0])} / "
         f"{_f(deg[PAPER_STEP1][-1, 0] - deg[PAPER_ITER][-1, 0])} deg further."],
        ["After, t = 0 / 3 s (deg): exact model (the true compensation)", "38 / 57.4",
         f"{_chains(deg[EXACT_ITER][0])}<br>{_chains(deg[EXACT_ITER][-1])}",
         f"{_f(deg[EXACT_ITER][0, 0] - P0['theta_compensated_start_deg'])} / "
         f"{_f(deg[EXACT_ITER][-1, 0] - P0['theta_compensated_end_deg'])} deg above the paper's: "
         "the paper model over-predicts the error it compensates (below)."],
        ["'Compensation value' 40.5 - 38 + 1.1 (deg); command at t = 0", "3.6; 36.9",
         f"{_f(nom[0, 0] - deg[EXACT_ITER][0, 0])}; {_f(deg[EXACT_ITER][0, 0])} (exact)",
         f"The 1.1 deg is the driving error 0.02 rad = {_f(dth_deg)} deg. It is already inside "
         "dP (eq. 10 is most of it), so subtracting it again counts it twice."],
        ["Appendix A: residual after compensation, max |x|, |y|, |z| (mm)",
         " / ".join(_f(v) for v in pub_res["max_abs_xyz_mm"]),
         f"paper model: {_g(res_model['paper'])} (3-D max)<br>exact: {_g(res_model['exact'])}",
         "Ours follows the paper's scheme to convergence; the published column is not a "
         "compensated position (below)."],
        ["Appendix A: residual after compensation, RMS of the 3-D distance (mm)",
         _f(pub_res["rms_3d_mm"]),
         f"paper model: {_g(s['paper']['residual_after_rms_mm'])}<br>exact: "
         f"{_g(s['exact']['residual_after_rms_mm'])}", ""],
        ["Appendix A: error before compensation, max |x|, |y|, |z| (mm)",
         " / ".join(_f(v) for v in np.abs(pub.before - pub.ideal).max(axis=0)),
         "paper model: " + " / ".join(_f(v) for v in np.abs(e["paper"]).max(axis=0))
         + "<br>exact: " + " / ".join(_f(v) for v in np.abs(e["exact"]).max(axis=0)),
         "Published 'before' is ideal + the fitted curves, not the model (below)."],
    ]
    add(_table(["Quantity", "Paper", "Ours (chains 1 / 2 / 3)", "Why they differ"], rows))

    # ---- explanations
    add("<h2>Every difference, explained</h2><ol>")
    add("<li><b>Nominal angles</b> agree (40.54 / 59.80 deg vs the printed 40.5 / 59.8).</li>")
    add(f"<li><b>The published 'before' column is ideal + the fitted curves</b>, to "
        f"{_g(chk['before_vs_ideal_plus_fit_max_mm'])} mm (the table's 4-decimal rounding), not "
        f"the model: it differs from the paper model's own error by up to "
        f"{_f(chk['before_vs_paper_model_max_x_mm'])} mm in x (the quadratic cannot follow the "
        f"model's x error near t = 0 and 3 s, where the model gives 0 and the fit "
        f"{_f(ex.published_fit.evaluate(0.0)[0])} mm), {_f(chk['before_vs_paper_model_max_y_mm'])} mm "
        f"in y and {_f(chk['before_vs_paper_model_max_z_mm'])} mm in z.</li>")
    add(f"<li><b>The 38.0 / 57.4 deg</b> are the nominal inverse of P - dP after one bias step: "
        f"with the fitted curves (the paper's eq. 14) chain 2 gives {_f(deg[PAPER_FIT][0, 1])} / "
        f"{_f(deg[PAPER_FIT][-1, 1])} deg, with the model itself all chains give "
        f"{_f(deg[PAPER_STEP1][0, 0])} / {_f(deg[PAPER_STEP1][-1, 0])} deg. Chains differ on the "
        f"fitted route ({_chains(deg[PAPER_FIT][0])} deg at t = 0) because the x fit is "
        f"{_f(ex.published_fit.evaluate(0.0)[0])} mm at t = 0 where the model (by the robot's "
        "symmetry) has 0.</li>")
    add(f"<li><b>Exact vs the paper's compensated angles</b>: the exact compensation commands "
        f"{_f(deg[EXACT_ITER][0, 0])} / {_f(deg[EXACT_ITER][-1, 0])} deg, "
        f"{_f(deg[EXACT_ITER][0, 0] - P0['theta_compensated_start_deg'])} / "
        f"{_f(deg[EXACT_ITER][-1, 0] - P0['theta_compensated_end_deg'])} deg above the paper's 38 / 57.4. "
        f"The paper model predicts dy = {_f(e['paper'][0, 1])} mm at t = 0, the exact model "
        f"{_f(e['exact'][0, 1])} mm (linear: {_f(e['linear'][0, 1])} mm): eq. (10) adds each chain's "
        "open-loop elbow displacement a dtheta as if that chain alone moved the platform "
        f"(3 x a cos(theta) dtheta = {_f(3 * 200 * np.cos(ex.theta_nominal[0, 0]) * 0.02)} mm in y "
        "at t = 0), while in the closed loop only the component of each elbow's motion along its "
        "own driven arm moves the platform. Over the path the paper model's error reaches "
        f"{_f(s['paper']['error_before_max_mm'])} mm, the exact {_f(s['exact']['error_before_max_mm'])} mm.</li>")
    add(f"<li><b>The 3.6 deg remark</b>: 40.5 - 38 = 2.5 deg is the bias step; the added 1.1 deg "
        f"is the driving error 0.02 rad ({_f(dth_deg)} deg) subtracted a second time. The true "
        f"correction at t = 0 is {_f(true_corr0)} deg: the driving error itself plus "
        f"{_f(true_corr0 - dth_deg)} deg for the structural errors. Commanding the fitted-route "
        f"angles lowered by the driving error ({_chains(deg[PAPER_REMARK][0])} deg at t = 0, the "
        f"paper's 36.9) puts the tool {_f(dev0[PAPER_REMARK][1])} mm above the target at t = 0.</li>")
    add(f"<li><b>The published 'after' column</b> equals ideal minus the paper model's structural "
        f"(non-driving) error, i.e. the biased target P - dP plus only the driving-error part dP^D of "
        f"eq. (10), to {_g(chk['after_vs_ideal_minus_structural_max_mm'])} mm (rounding). That is "
        "what one gets if the bias removes the whole predicted error but the robot is then credited "
        "only with its driving error: the structural part (eqs. 7, 9, 12) is subtracted and never "
        "added back, so the published residual is minus the structural error, not a residual of "
        "the scheme. Its largest entry, "
        f"{_f(pub.residual[k15, 0])} mm in x at t = 1.5 s, is mostly the installation-error term of "
        f"eq. (7), {_f(dalpha_x15)} mm there: each chain contributes z dalpha, three chains "
        f"3 x {dalpha:g} rad x {_f(zmax, 0)} mm = {_f(3 * dalpha * zmax)} mm, whereas rotating all "
        f"three chains by dalpha only turns the whole robot by dalpha about Y ({_f(dalpha_x15_exact)} mm "
        "there, exact model). "
        f"Published residual: max {_f(pub_res['max_abs_xyz_mm'][0])} / {_f(pub_res['max_abs_xyz_mm'][1])} / "
        f"{_f(pub_res['max_abs_xyz_mm'][2])} mm in x / y / z, RMS {_f(pub_res['rms_3d_mm'])} mm. "
        f"Under the paper's own model, the scheme driven to convergence leaves "
        f"{_g(res_model['paper'])} mm ({it['paper']} iterations); under the exact model "
        f"{_g(res_model['exact'])} mm ({it['exact']} iterations).</li>")
    add("</ol>")

    # ---- where the tool goes
    add("<h2>The exact actual robot driven with each command</h2>")
    rows = []
    for label in ex.commands:
        r = st[label]
        rows.append([html.escape(label), _chains(deg[label][0]), _chains(deg[label][-1]),
                     " / ".join(_f(v, 3) for v in r["max_abs_xyz_mm"]), _f(r["max_3d_mm"], 3),
                     _f(r["rms_3d_mm"], 3)])
    add(_table(["Command", "t = 0 (deg)", "t = 3 s (deg)", "max |dx| / |dy| / |dz| (mm)",
                "max 3-D (mm)", "RMS 3-D (mm)"], rows))
    add("<p class='small'>Tool position of the actual robot (exact forward kinematics, Table 2's "
        "errors) minus the desired point, over the 31 points.</p>")

    # ---- per-model summary
    add("<h2>Each model as the robot's behaviour, compensated with itself (summary.json)</h2>")
    rows = []
    for m in MODELS:
        v = s[m]
        rows.append([m, _chains(v["theta1_compensated_start_deg"]), _chains(v["theta1_compensated_end_deg"]),
                     _f(v["error_before_max_mm"], 3), _f(v["error_before_rms_mm"], 3),
                     _g(v["residual_after_max_mm"]), _g(v["residual_after_rms_mm"]), str(it[m])])
    add(_table(["Model", "compensated t = 0 (deg)", "compensated t = 3 s (deg)", "error before max (mm)",
                "RMS (mm)", "residual after max (mm)", "RMS (mm)", "iterations (max)"], rows))

    # ---- singular poses
    sg = ex.singularity()
    add("<h2>How far the path stays from the singular poses (summary.json: singularity)</h2>")
    rows = [["largest error amplification along the path (nominal robot)",
             f"{_f(sg['max_amplification_mm_per_mm'])} mm/mm at t = {_f(sg['max_amplification_at_t_s'], 1)} s "
             f"(smallest {_f(sg['min_amplification_mm_per_mm'])}; near singular above "
             f"{sg['near_singular_threshold_mm_per_mm']:g})"],
            ["largest joint amplification", f"{_f(sg['max_joint_amplification_mm_per_rad'], 1)} mm/rad"]]
    sph = sg["singular_sphere"]
    if sph is not None:
        cen = ", ".join(f"{v:g}" for v in sph["centre_mm"])
        rows += [[f"smallest distance from the sphere |p - ({cen})| = {sph['radius_mm']:g} mm",
                  f"{_f(sg['min_distance_to_singular_sphere_mm'], 1)} mm at t = "
                  f"{_f(sg['min_distance_at_t_s'], 1)} s "
                  f"({'every point inside' if sg['path_inside_sphere'] else 'not all points inside'})"],
                 ["radius of the sphere's circle at y = "
                  + " / ".join(f"{v:g}" for v in sg["sphere_circle_at_path_heights"]["y_mm"]) + " mm",
                  " / ".join(_f(v, 1) for v in sg["sphere_circle_at_path_heights"]["radius_mm"])
                  + f" mm (the path: within {_f(sg['path_max_axis_distance_mm'], 1)} mm of the Y axis)"]]
    add(_table(["Quantity", "Value"], rows))
    add("<p>The error amplification is the largest tool displacement per mm of error along the "
        "driven arms (mm/mm, infinite at a parallel singularity, where the platform gains a "
        "freedom). " + ("The sphere applies since " + html.escape(sph["applies"]) + ". " if sph else "")
        + html.escape(sg["meaning"]) + " Command: <code>deltacomp workspace --grid "
        "\"plane=xz,y_mm=-600:-400:3,x_mm=-400:400:81,z_mm=-400:400:81\" --out ws/</code> draws "
        "the amplification and the singular locus per slice.</p>")

    # ---- fits
    add("<h2>Fitted error curves (section 5)</h2>")
    rows = []
    for f in (ex.published_fit, ex.fit):
        for q, eq in enumerate(f.describe()):
            rows.append([html.escape(f.label) if q == 0 else "", html.escape(eq),
                         _f(f.residual_rms[q], 3), _f(f.residual_max[q], 3)])
    add(_table(["Fit", "Equation (t in s, mm)", "RMS vs paper model (mm)", "max (mm)"], rows))
    add("<p>The paper's x curve -2.22 (t - 0.25)(t - 2.75) misses the model by "
        f"{_f(ex.published_fit.residual_max[0])} mm at the ends; a least-squares quadratic does "
        f"better ({_f(ex.fit.residual_max[0])} mm) but a quadratic cannot follow the model's x "
        "error closely. Compensating with fitted curves cannot be better than the fit.</p>")

    # ---- figures
    add("<h2>Figures</h2>")
    caps = {
        "fig6": "Fig. 6: transfer coefficients of the driving-arm length error da (paper: solid, "
        "linear closed loop: dashed), per chain.",
        "fig7": "Fig. 7: transfer coefficients of the driving error dtheta.",
        "fig8": "Fig. 8: total error along the path under each model, with the paper's published "
        "fitted curves and our least-squares fit (dashed).",
        "fig9": "Fig. 9: driving angle before and after compensation; circles and squares are the "
        "paper's printed values.",
        "fig10": "Fig. 10: displacement before and after compensation (top) and minus the ideal "
        "(bottom), for the actual robot (exact model); markers are the published Appendix A.",
        "fig11": "Fig. 11: trajectory in space before and after compensation.",
    }
    for name, cap in caps.items():
        b64 = base64.b64encode(pngs[name]).decode("ascii")
        add(f"<figure><img alt='{name}' src='data:image/png;base64,{b64}'>"
            f"<figcaption>{html.escape(cap)}</figcaption></figure>")

    # ---- appendix
    add("<h2>Appendix A beside ours (deviation from the ideal, mm)</h2>")
    rows = []
    for k in range(len(ex.t_s)):
        pr = pub.residual[k]
        rp = ex.reached[PAPER_ITER][k] - ex.ideal[k]
        rf = ex.reached[PAPER_FIT][k] - ex.ideal[k]
        rows.append([_f(ex.t_s[k], 1)] + [_f(v, 3) for v in pr] + [_f(v, 3) for v in rp]
                    + [_f(v, 3) for v in rf]
                    + [_g(float(np.linalg.norm(ex.reached[EXACT_ITER][k] - ex.ideal[k])))])
    add(_table(["t (s)", "published after: dx", "dy", "dz", "actual robot, paper-model comp.: dx",
                "dy", "dz", "actual robot, paper's fits: dx", "dy", "dz",
                "actual robot, exact comp.: |d|"], rows, "small"))
    add("<p class='small'>Files: fig6..fig11 (PNG and SVG); appendix_a.csv, Appendix A computed "
        "the paper's way: the paper's error model (eqs. 7-13) taken as the robot's behaviour, "
        "before = ideal + dP_paper(ideal), after = Q + dP_paper(Q) with Q the target biased by the "
        "paper's iterative scheme (section 4.2) to 1e-9 mm; appendix_a_exact.csv, the same table "
        "for the actual robot (Table 2's errors, exact forward kinematics): before = driven with "
        "the nominal inverse, after = driven with the exact-model compensation (to 1e-9 mm); "
        "both for t = 0..3 s, lengths in mm; summary.json.</p></body></html>")
    return "\n".join(parts)


# --------------------------------------------------------------------------- writing
def _png_svg(fig) -> tuple[bytes, bytes]:
    b1, b2 = io.BytesIO(), io.BytesIO()
    fig.savefig(b1, format="png", dpi=110, bbox_inches="tight")
    fig.savefig(b2, format="svg", bbox_inches="tight")
    return b1.getvalue(), b2.getvalue()


def write_paper_outputs(ex: PaperExample, out_dir: str | Path) -> list[Path]:
    """Write :data:`OUTPUT_FILES` into ``out_dir`` and return their paths.

    Everything is rendered into a temporary folder beside ``out_dir`` first and then moved into
    place (:class:`deltacomp.io.OutputFolder` with ``merge=True``), so a failure leaves no
    partial output. A new ``out_dir`` is created by one rename; in an existing one only these
    files are replaced (each by a rename), other files are kept.
    """
    out = Path(out_dir)
    with OutputFolder(out, merge=True) as folder:
        tmp = folder.path
        figs = _figures(ex)
        pngs = {}
        for name, fig in figs.items():
            png, svg = _png_svg(fig)
            pngs[name] = png
            atomic_write_bytes(tmp / f"{name}.png", png)
            atomic_write_bytes(tmp / f"{name}.svg", svg)
        for kind, fname in (("paper", "appendix_a.csv"), ("exact", "appendix_a_exact.csv")):
            cols, rows = ex.appendix_table(kind)
            write_csv(tmp / fname, cols, rows)  # header first; report.html says what each holds
        write_json(tmp / "summary.json", ex.to_dict())
        atomic_write_text(tmp / "report.html", _report_html(ex, pngs))
        missing = [f for f in OUTPUT_FILES if not (tmp / f).is_file()]
        if missing:  # pragma: no cover - a programming error
            raise DeltaCompError(f"internal error: {missing} not written")
    return [out / f for f in OUTPUT_FILES]
