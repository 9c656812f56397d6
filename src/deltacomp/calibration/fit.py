"""The fit: :func:`calibrate` checks the rows on the start robot, chooses the base parameters,
and fits them by nonlinear least squares (``scipy.optimize.least_squares`` with the analytic
Jacobian), optionally with a robust loss whose outlier rows are named and left out of a final
least-squares refit; standard errors come from the Jacobian and the residual variance."""

from __future__ import annotations

import math
from typing import Iterable, Mapping

import numpy as np
from numpy.typing import NDArray

from ..exceptions import ConvergenceError, ParameterError, UnreachableError
from ..geometry import DeltaRobot
from ..kinematics import FORWARD_REASONS, conditioning, describe_chain_reasons, solve_forward, solve_inverse
from .frame import _kabsch
from .identify import Identifiability, _analyse, _what, identifiability
from .measurements import MeasurementError, Measurements, _raise_rows
from .model import _make_model, _Model, _start_vector, parameter_candidates, parameter_unit, resolve_names
from .poses import random_poses
from .results import CalibrationResult, Outlier, ParameterEstimate, ResidualStats

__all__ = ["LOSSES", "calibrate"]

#: Loss functions of :func:`calibrate` (those of ``scipy.optimize.least_squares``).
LOSSES: tuple[str, ...] = ("linear", "soft_l1", "huber")


def _validate(robot: DeltaRobot, meas: Measurements, frame: bool, max_deviation_mm: float | None,
              angle_tol_rad: float = 1e-6) -> None:
    """Row checks on the start robot: angles in its range, positions reachable, no gross
    deviation. Raises naming the rows (nothing is fitted before every row passes)."""
    n, m = meas.n_positions, meas.n_distances
    th = meas.all_theta  # positions, then A poses, then B poses

    def per_row(mask: NDArray[np.bool_]) -> tuple[NDArray, NDArray]:
        return mask[:n], mask[n : n + m] | mask[n + m :]

    def deg(t: NDArray) -> str:
        return ", ".join(f"{v:.6g}" for v in np.degrees(t))

    def detail_p(extra=None):
        return lambda r: f"theta ({deg(th[r])}) deg" + (f": {extra(r)}" if extra else "")

    def detail_d(r: int) -> str:
        return f"thetaA ({deg(th[n + r])}) deg, thetaB ({deg(th[n + m + r])}) deg"

    what = "start" if not robot.is_nominal else "nominal"
    bp, bd = per_row((np.abs(th) > math.pi).any(axis=-1))
    _raise_rows(MeasurementError, "row(s) with a driving angle outside -180..180 deg", bp, bd, meas,
                detail_p(), detail_d, hint="(angles in degrees; check the units)")
    chains = robot.chains()
    fw = solve_forward(th, chains)
    bp, bd = per_row(~fw.reachable)
    _raise_rows(
        UnreachableError,
        f"row(s) with driving angles outside the robot's range (no forward solution on the {what} robot)",
        bp, bd, meas, detail_p(lambda r: FORWARD_REASONS[int(fw.reason[r])]), detail_d,
    )
    inv = solve_inverse(fw.points, chains)
    dth = np.abs(np.angle(np.exp(1j * (inv.theta - th))))
    off_branch = ~(np.nan_to_num(dth, nan=np.inf) <= angle_tol_rad).all(-1)
    cond = conditioning(fw.points, th, chains)
    singular = ~(cond.parallel > 1e-3) | ~(cond.serial > 1e-3)
    bp, bd = per_row(off_branch | singular)
    _raise_rows(
        UnreachableError,
        f"row(s) with driving angles outside the {what} robot's working range (a pose off the "
        "elbow-outward branch, or a singular pose)",
        bp, bd, meas, detail_p(), detail_d,
    )
    T = fw.points
    pts = meas.points
    if frame:
        pts = _kabsch(T[:n], pts).inverse_apply(pts)
    if n:
        res = solve_inverse(pts, chains)
        _raise_rows(
            UnreachableError,
            "position row(s) that no pose of the robot can reach"
            + (" (after aligning the instrument frame)" if frame else ""),
            ~res.reachable, np.zeros(m, bool), meas,
            lambda r: f"point ({', '.join(f'{v:.6g}' for v in meas.points[r])}) mm: "
            + describe_chain_reasons(res.reason[r]),
            hint="(positions in mm in the robot's frame" + ("" if frame else ", or use an instrument frame (--frame)") + ")",
        )
    limit = 0.25 * robot.a if max_deviation_mm is None else max_deviation_mm
    dev_p = np.linalg.norm(T[:n] - pts, axis=-1)
    dev_d = np.abs(np.linalg.norm(T[n : n + m] - T[n + m :], axis=-1) - meas.distance)
    _raise_rows(
        MeasurementError,
        f"row(s) more than {limit:.6g} mm from what the {what} robot predicts for the commanded "
        "angles (max_deviation_mm)",
        dev_p > limit, dev_d > limit, meas,
        lambda r: f"{dev_p[r]:.6g} mm off", lambda r: f"{dev_d[r]:.6g} mm off",
        hint="(wrong units, swapped columns, a row of another pose"
        + ("" if frame else ", or an unaligned instrument frame: use --frame") + ")",
    )


def _robust_scale(r: NDArray[np.float64]) -> float:
    med = np.median(np.abs(r)) if r.size else 0.0
    return float(1.4826 * med)


def _studentized(model: _Model, full: NDArray, fidx: NDArray, r: NDArray, rtol: float) -> NDArray:
    """Residuals divided by ``sqrt(1 - h_kk)`` (``h``: the hat matrix of the linearised fit), so
    that every row has the same variance whatever its leverage."""
    J = model.jacobian(full)[:, fidx]
    norms = np.linalg.norm(J, axis=0)
    U, sv, _ = np.linalg.svd(J / np.where(norms > 0, norms, 1.0), full_matrices=False)
    keep = sv > rtol * sv[0]
    h = np.sum(U[:, keep] ** 2, axis=1)
    return r / np.sqrt(np.maximum(1.0 - h, 1e-6))


def _row_scores(r: NDArray[np.float64], n_pos: int, s: float) -> tuple[NDArray, NDArray]:
    rp = r[: 3 * n_pos].reshape(n_pos, 3)
    rd = r[3 * n_pos :]
    if not s > 1e-150:  # noise-free fit: nothing is improbable
        return np.zeros(n_pos), np.zeros(rd.size)
    return np.sum(rp * rp, axis=-1) / s**2, rd * rd / s**2


def _parse_bounds(bounds: Mapping[str, tuple[float, float]] | None, fitted: list[str]) -> tuple[NDArray, NDArray]:
    lo = np.full(len(fitted), -np.inf)
    hi = np.full(len(fitted), np.inf)
    for key, (a, b) in (bounds or {}).items():
        names = resolve_names([key], frame=True) or []
        hit = False
        for n in names:
            if n in fitted:
                k = fitted.index(n)
                lo[k], hi[k] = float(a), float(b)
                hit = True
        if not hit:
            raise ParameterError(f"bound on {key!r}: no such fitted parameter (fitted: {', '.join(fitted)})")
        if not float(a) < float(b):
            raise ParameterError(f"bound on {key!r}: lower {a} must be below upper {b}")
    return lo, hi


def _structural_rank(robot: DeltaRobot, meas: Measurements, frame: bool, cand: list[str], rtol: float) -> int:
    """Rank of the identification problem for 40 generic poses of the kinds in ``meas`` (the
    number of parameters the measurements could identify with enough rows)."""
    rng = np.random.default_rng(12345)
    th = random_poses(robot.nominal(), 80, rng)
    generic = Measurements()
    if meas.n_positions:
        generic = generic.combined(Measurements.from_positions(th[:40], robot.forward(th[:40], unreachable="nan")))
    if meas.n_distances:
        generic = generic.combined(Measurements.from_distances(th[:40], th[40:], np.ones(40)))
    return identifiability(robot, generic, cand, frame=frame, rtol=rtol).rank


def _need_message(p: int, meas: Measurements) -> str:
    return (
        f"{p} parameters to fit need more than {p} equations (3 per position row, 1 per distance "
        f"row): at least {p // 3 + 1} position rows, or {p + 1} distance rows; got "
        f"{meas.n_positions} position and {meas.n_distances} distance rows = {meas.n_equations} equations"
    )


class _LeastSquares:
    """The least-squares problem in the fitted parameters ``x``: weighted residuals and Jacobian of
    the equations selected by :attr:`mask` (every row at first, the inlier rows for a refit), and
    the residual evaluations counted over every pass (:attr:`nfev`)."""

    def __init__(self, model: _Model, full0: NDArray[np.float64], fidx: NDArray[np.int64], lo: NDArray,
                 hi: NDArray, max_nfev: int, mask: NDArray[np.bool_]) -> None:
        self.model = model
        self.full0 = full0
        self.fidx = fidx
        self.lo = lo
        self.hi = hi
        self.max_nfev = max_nfev
        self.mask = mask
        self.nfev = 0

    def expand(self, x: NDArray) -> NDArray:
        """The full parameter vector: the start values, ``x`` at the fitted parameters."""
        full = self.full0.copy()
        full[self.fidx] = x
        return full

    def fun(self, x: NDArray) -> NDArray:
        try:
            return self.model.residuals(self.expand(x))[self.mask]
        except ConvergenceError:  # a trial step left the assembly mode: trf shrinks its region
            return np.full(int(self.mask.sum()), np.nan)

    def jac(self, x: NDArray) -> NDArray:
        return self.model.jacobian(self.expand(x))[self.mask][:, self.fidx]

    def run(self, x: NDArray, loss: str, scale: float):
        """One ``scipy.optimize.least_squares`` pass from ``x`` (its ``OptimizeResult``)."""
        from scipy.optimize import least_squares

        sol = least_squares(self.fun, x, jac=self.jac, bounds=(self.lo, self.hi), method="trf", loss=loss,
                            f_scale=scale, x_scale="jac", max_nfev=self.max_nfev,
                            xtol=1e-12, ftol=1e-12, gtol=1e-12)
        self.nfev += sol.nfev
        return sol


def _equations(rows_p: NDArray[np.bool_], rows_d: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The equations of the selected position rows (3 each) and distance rows (1 each)."""
    return np.concatenate([np.repeat(rows_p, 3), rows_d])


def _base_parameters(robot: DeltaRobot, meas: Measurements, model: _Model, full0: NDArray[np.float64],
                     fit: str | Iterable[str] | None, frame: bool,
                     rtol: float) -> tuple[list[str], list[int], Identifiability]:
    """The candidate parameters, their indices in the full vector and their identifiability at the
    start (whose base set is what :func:`calibrate` fits). Raises when the rows are too few for the
    parameters, when an explicit ``fit`` is rank-deficient (naming the combination), or when
    nothing is identifiable."""
    all_names = model.full_names()
    explicit = resolve_names(fit, frame=frame)
    cand = explicit or all_names
    cidx = [all_names.index(n) for n in cand]
    if explicit is not None and len(explicit) >= meas.n_equations:
        raise MeasurementError(_need_message(len(explicit), meas))
    if explicit is None and meas.n_equations <= len(cand):
        # the data may limit the rank: say what the parameters need, from generic poses
        p_struct = _structural_rank(robot, meas, frame, cand, rtol)
        if meas.n_equations <= p_struct:
            raise MeasurementError(_need_message(p_struct, meas))
    Jw0 = model.jacobian(full0)
    idf0 = _analyse(Jw0[:, cidx], model.position_effect(full0)[cidx], cand, rtol, _what(meas))
    if explicit is not None and not idf0.full_rank:
        deps = "; ".join(f"{d.direction} ({d.acts_as})" for d in idf0.dependencies)
        raise ParameterError(
            f"the chosen parameters cannot all be identified from {_what(meas)} (rank "
            f"{idf0.rank} of {len(cand)}): unidentifiable combination(s): {deps}. Drop "
            f"{', '.join(idf0.fixed)} from the list, or leave the choice to the automatic base set"
        )
    if not idf0.base:
        raise ParameterError(f"no parameter can be identified from {_what(meas)}")
    if len(idf0.base) >= meas.n_equations:
        raise MeasurementError(_need_message(len(idf0.base), meas))
    return cand, cidx, idf0


def _robust_passes(ls: _LeastSquares, x: NDArray, loss: str, f_scale: float | None,
                   r_before: NDArray) -> tuple[NDArray, float, bool, list[str]]:
    """Passes of the robust ``loss`` from ``x``: with ``f_scale = 2.5 * s`` (``s``: the MAD scale of
    the residuals, ``r_before`` at first, re-estimated after each pass) until ``s`` settles, or one
    pass at a fixed ``f_scale``. Returns the solution, the scale of the last pass, whether every
    pass converged and their messages."""
    converged = True
    messages = []
    s = _robust_scale(r_before) if f_scale is None else f_scale
    for _ in range(8):
        scale = max(2.5 * s if f_scale is None else f_scale, 1e-12)
        sol = ls.run(x, loss, scale)
        x = sol.x
        used_scale = scale
        converged = converged and sol.status > 0
        messages.append(sol.message)
        if f_scale is not None:
            break
        s_new = _robust_scale(ls.model.residuals(ls.expand(x)))
        if abs(s_new - s) <= 0.05 * s:
            break
        s = s_new
    return x, used_scale, converged, messages


def _outlier_scores(model: _Model, full: NDArray, fidx: NDArray, n_pos: int, rtol: float,
                    outlier_probability: float) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Chi-square scores of the position and distance rows at ``full`` (studentized residuals over
    the noise level) and which rows exceed the ``1 - outlier_probability`` quantile:
    ``sp, sd, out_p, out_d``."""
    from scipy.stats import chi2

    r_all = _studentized(model, full, fidx, model.residuals(full), rtol)
    # noise level: MAD first, then the RMS of the rows that are not grossly off (efficient)
    sp, sd = _row_scores(r_all, n_pos, _robust_scale(r_all))
    gross = np.concatenate([np.repeat(sp > chi2.ppf(1 - 1e-9, 3), 3), sd > chi2.ppf(1 - 1e-9, 1)])
    s_rob = float(np.sqrt(np.mean(r_all[~gross] ** 2))) if (~gross).any() else 0.0
    sp, sd = _row_scores(r_all, n_pos, s_rob)
    out_p = sp > chi2.ppf(1.0 - outlier_probability, 3)
    out_d = sd > chi2.ppf(1.0 - outlier_probability, 1)
    return sp, sd, out_p, out_d


def _covariance(J: NDArray[np.float64], effect: NDArray[np.float64], s2: float,
                rtol: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Covariance ``s2 (J^T J)^-1`` of the fitted parameters and their standard errors, from the SVD
    of ``J`` with each column scaled by its position ``effect`` (a direction whose singular value is
    below ``rtol`` times the largest gets an infinite variance)."""
    scale = np.where(effect > 0, effect, 1.0)
    U, sv, Vt = np.linalg.svd(J / scale, full_matrices=False)
    inv_sv2 = np.where(sv > rtol * sv[0], 1.0 / sv**2, np.inf)
    cov = (Vt.T * inv_sv2) @ Vt / np.outer(scale, scale) * s2
    return cov, np.sqrt(np.abs(np.diag(cov)))


def _parameter_estimates(frame: bool, all_names: list[str], fitted: list[str], idf0: Identifiability,
                         full: NDArray, full0: NDArray, x: NDArray, lo: NDArray, hi: NDArray,
                         se: NDArray) -> list[ParameterEstimate]:
    """One :class:`ParameterEstimate` per candidate parameter: fitted (standard error, what it
    estimates, whether it lies on a bound), fixed as not identifiable, or fixed as not selected."""
    fixed_reason = {d.fixed: d for d in idf0.dependencies}
    est_text = idf0.estimates
    params = []
    for n in parameter_candidates(frame):
        k = all_names.index(n)
        if n in fitted:
            j = fitted.index(n)
            at_b = bool(np.isclose(x[j], lo[j]) or np.isclose(x[j], hi[j]))
            params.append(ParameterEstimate(n, parameter_unit(n), float(full[k]), float(full0[k]), float(se[j]),
                                            "fitted", est_text.get(n, n), at_b))
        elif n in fixed_reason:
            d = fixed_reason[n]
            params.append(ParameterEstimate(n, parameter_unit(n), float(full[k]), float(full0[k]), math.nan,
                                            f"fixed: not identifiable ({d.acts_as})", n))
        else:
            params.append(ParameterEstimate(n, parameter_unit(n), float(full[k]), float(full0[k]), math.nan,
                                            "fixed: not selected", n))
    return params


def _unweighted(r: NDArray[np.float64], meas: Measurements) -> tuple[NDArray, NDArray]:
    """Weighted residuals back in mm: position rows ``(n, 3)``, distance rows ``(m,)``."""
    n_pos = meas.n_positions
    rp = r[: 3 * n_pos].reshape(n_pos, 3) * meas.sigma[:, None]
    rd = r[3 * n_pos :] * meas.distance_sigma
    return rp, rd


def _outlier_rows(meas: Measurements, ap: NDArray, ad: NDArray, sp: NDArray, sd: NDArray, out_p: NDArray,
                  out_d: NDArray) -> list[Outlier]:
    """The flagged rows with their residual (mm) after the fit and their score."""
    return [
        Outlier(meas.position_labels[i], "position", int(i), float(np.linalg.norm(ap[i])), float(sp[i]))
        for i in np.flatnonzero(out_p)
    ] + [
        Outlier(meas.distance_labels[i], "distance", int(i), float(abs(ad[i])), float(sd[i]))
        for i in np.flatnonzero(out_d)
    ]


def calibrate(
    robot: DeltaRobot,
    measurements: Measurements,
    *,
    fit: str | Iterable[str] | None = None,
    frame: bool = False,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    loss: str = "linear",
    f_scale: float | None = None,
    rtol: float = 1e-8,
    outlier_probability: float = 1e-4,
    refit_inliers: bool = True,
    max_deviation_mm: float | None = None,
    max_nfev: int = 200,
) -> CalibrationResult:
    """Identify ``robot``'s error parameters from ``measurements``.

    Parameters
    ----------
    robot : DeltaRobot
        The start robot: its nominal geometry is kept, its errors are the start values (and the
        values of every parameter not fitted). Usually the nominal robot.
    measurements : Measurements
        Position and/or distance rows.
    fit : str or list of str, optional
        Parameters to fit (:func:`resolve_names`). Default: the automatic base set of all
        candidates. An explicit list that the measurements cannot separate raises
        :class:`~deltacomp.ParameterError` naming the combination.
    frame : bool
        Also fit the rigid transform from the robot to the instrument frame (6 parameters).
    bounds : dict of name to (lo, hi), optional
        Bounds in mm / rad on fitted parameters (names as in ``fit``; a source name applies to
        its three chains).
    loss : {'linear', 'soft_l1', 'huber'}
        ``'linear'`` is ordinary least squares. A robust loss runs passes with
        ``f_scale = 2.5 * s`` (``s``: the MAD estimate of the residual scale, re-estimated each
        pass) until ``s`` settles; rows whose chi-square score exceeds the
        ``1 - outlier_probability`` quantile are reported as outliers and, with
        ``refit_inliers``, left out of a final least-squares refit that gives the estimates and
        standard errors.
    f_scale : float, optional
        Fixed robust-loss scale in weighted residual units (mm when no sigma is given).
    rtol : float
        Numerical-rank tolerance of the identifiability analysis.
    outlier_probability : float
        Probability that an ordinary row is flagged as an outlier (default 1e-4: a row needs a
        residual of about 4.6 sigma per coordinate, 3.9 sigma for a distance).
    max_deviation_mm : float, optional
        Rows farther than this from the start robot's prediction are rejected as bad input
        (default a quarter of the driving-arm length).
    max_nfev : int
        Residual evaluations per least-squares pass.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    MeasurementError, UnreachableError
        Bad rows (named): non-finite values, angles outside the robot's range, positions no pose
        reaches, too few rows for the parameters.
    ParameterError
        Unknown names, a rank-deficient explicit ``fit`` (the combination is named), bad bounds.
    """
    if loss not in LOSSES:
        raise ParameterError(f"loss: expected one of {', '.join(LOSSES)}, got {loss!r}")
    if measurements.n_equations == 0:
        raise MeasurementError("no measurement rows")
    _validate(robot, measurements, frame, max_deviation_mm)
    model = _make_model(robot, measurements, frame)
    full0 = _start_vector(robot, model, measurements)
    all_names = model.full_names()
    cand, cidx, idf0 = _base_parameters(robot, measurements, model, full0, fit, frame, rtol)
    fitted = idf0.base
    fidx = np.array([all_names.index(n) for n in fitted])
    lo, hi = _parse_bounds(bounds, fitted)

    rows_p = np.ones(measurements.n_positions, bool)
    rows_d = np.ones(measurements.n_distances, bool)
    ls = _LeastSquares(model, full0, fidx, lo, hi, max_nfev, _equations(rows_p, rows_d))
    x0 = np.clip(full0[fidx], lo, hi)
    r_before = model.residuals(ls.expand(x0))
    if loss == "linear":
        sol = ls.run(x0, "linear", 1.0)
        x, used_scale, converged, messages = sol.x, math.nan, sol.status > 0, [sol.message]
    else:
        x, used_scale, converged, messages = _robust_passes(ls, x0, loss, f_scale, r_before)
    sp, sd, out_p, out_d = _outlier_scores(model, ls.expand(x), fidx, measurements.n_positions, rtol,
                                           outlier_probability)
    if loss != "linear" and refit_inliers and (out_p.any() or out_d.any()):
        rows_p, rows_d = ~out_p, ~out_d
        ls.mask = _equations(rows_p, rows_d)
        if len(fitted) >= int(ls.mask.sum()):
            raise MeasurementError(
                f"after removing {int(out_p.sum() + out_d.sum())} outlier row(s) too few rows remain: "
                + _need_message(len(fitted), measurements.subset(rows_p, rows_d))
            )
        sol = ls.run(x, "linear", 1.0)
        x = sol.x
        converged = converged and sol.status > 0
        messages.append(sol.message)
    full = ls.expand(x)
    # ---- statistics on the rows used in the final pass
    mask = ls.mask
    r_used = model.residuals(full)[mask]
    J_all = model.jacobian(full)
    dof = int(mask.sum()) - len(fitted)
    s2 = float(r_used @ r_used / dof) if dof > 0 else math.nan
    cov, se = _covariance(J_all[mask][:, fidx], model.position_effect(full)[fidx], s2, rtol)
    idf = _analyse(J_all[mask][:, cidx], model.position_effect(full)[cidx], cand, rtol, _what(measurements))
    # ---- assemble
    bp, bd = _unweighted(r_before, measurements)
    ap, ad = _unweighted(model.residuals(full), measurements)
    return CalibrationResult(
        robot=model.robot_with(full),
        start=robot,
        frame=model.frame(full),
        parameters=_parameter_estimates(frame, all_names, fitted, idf0, full, full0, x, lo, hi, se),
        fitted=list(fitted),
        covariance=cov,
        identifiability=idf,
        residual_std=math.sqrt(s2) if dof > 0 else math.nan,
        dof=dof,
        before=ResidualStats.from_residuals(bp, bd),
        after=ResidualStats.from_residuals(ap[rows_p], ad[rows_d]),
        before_position_residuals_mm=bp,
        before_distance_residuals_mm=bd,
        position_residuals_mm=ap,
        distance_residuals_mm=ad,
        outliers=_outlier_rows(measurements, ap, ad, sp, sd, out_p, out_d),
        loss=loss,
        f_scale=used_scale,
        converged=bool(converged),
        message="; ".join(dict.fromkeys(messages)),
        nfev=ls.nfev,
    )
