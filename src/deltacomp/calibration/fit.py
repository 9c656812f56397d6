"""The fit: :func:`calibrate` checks the rows on the start robot, chooses the base parameters,
and fits them by nonlinear least squares (``scipy.optimize.least_squares`` with the analytic
Jacobian), optionally with a robust loss whose outlier rows are named and left out of a final
least-squares refit; standard errors come from the Jacobian and the residual variance."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Iterable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from ..exceptions import ConvergenceError, ParameterError, UnreachableError
from ..geometry import DeltaRobot
from ..kinematics import FORWARD_REASONS, pose_conditioning, solve_forward, solve_inverse
from ._family import characteristic_length, conditioning, is_rotary, without_limits
from .frame import _kabsch
from .identify import (Identifiability, _analyse, _blind_directions, _held, _keep_weights, _pivoted_order,
                       _trimmed_base, _what)
from .kinds import MEASUREMENT_KINDS
from .measurements import MeasurementError, Measurements, _and, _raise_block, _raise_rows
from .model import _make_model, _Model, _start_vector, resolve_names
from .poses import random_poses
from .results import CalibrationResult, Outlier, ParameterEstimate, ResidualStats

__all__ = ["LOSSES", "calibrate"]

#: Loss functions of :func:`calibrate` (those of ``scipy.optimize.least_squares``).
LOSSES: tuple[str, ...] = ("linear", "soft_l1", "huber")


def _validate(robot: DeltaRobot, meas: Measurements, frame: bool, max_deviation_mm: float | None,
              angle_tol_rad: float = 1e-6) -> None:
    """Row checks on the start robot: angles in its range, poses reachable and on the working
    branch, the kinds' own checks (position rows reachable), no gross deviation. Raises naming the
    rows (nothing is fitted before every row passes)."""
    th = meas.all_theta  # block by block, pose by pose
    blocks = meas.rows
    slices = meas.pose_slices()

    def per_row(mask: NDArray[np.bool_]) -> list[NDArray[np.bool_]]:
        """A mask over the poses as one over each block's rows (any of its poses)."""
        return [mask[sl].reshape(b.kind.n_poses, len(b)).any(axis=0) for b, sl in zip(blocks, slices)]

    def poses(extra=None) -> list:
        """Each block's rows described by their poses (and, for a row of one pose, ``extra`` of
        the pose's index in ``th``)."""
        fam = {} if is_rotary(robot) else {"family": robot.family}

        def describe(b, sl):
            one = extra is not None and b.kind.n_poses == 1
            return lambda r: b.kind.describe_poses(b.theta[:, r], **fam) + (f": {extra(sl.start + r)}" if one else "")
        return [describe(b, sl) for b, sl in zip(blocks, slices)]

    what = "start" if not robot.is_nominal else "nominal"
    rotary = is_rotary(robot)
    family = robot.family
    if rotary:
        _raise_rows(MeasurementError, "row(s) with a driving angle outside -180..180 deg", meas,
                    per_row((np.abs(th) > math.pi).any(axis=-1)), poses(), hint="(angles in degrees; check the units)")
        chains = robot.chains()
        fw = solve_forward(th, chains)
        reasons = FORWARD_REASONS
    else:
        # a measured row is where the actual robot was: the commands' travel limits (a linear
        # Delta's bed limit and endstops) do not apply to it
        chains = without_limits(robot).chains()
        fw = family.solve_forward(th, chains)
        reasons = family.forward_reasons
    _raise_rows(
        UnreachableError,
        f"row(s) with driving {'angles' if rotary else 'variables'} outside the robot's range (no forward "
        f"solution on the {what} robot)",
        meas, per_row(~fw.reachable), poses(lambda i: reasons[int(fw.reason[i])]),
    )
    if rotary:
        inv = solve_inverse(fw.points, chains)
        dth = np.abs(np.angle(np.exp(1j * (inv.theta - th))))
        off_branch = ~(np.nan_to_num(dth, nan=np.inf) <= angle_tol_rad).all(-1)
        cond = pose_conditioning(fw.points, th, chains)
        singular = ~(cond.parallel > 1e-3) | ~(cond.serial > 1e-3)
        _raise_rows(
            UnreachableError,
            f"row(s) with driving angles outside the {what} robot's working range (a pose off the "
            "elbow-outward branch, or a singular pose)",
            meas, per_row(off_branch | singular), poses(),
        )
    else:
        # the inverse of the forward's point must give the row's driving variables back (the
        # working branch); a pose at a singularity cannot be calibrated from
        inv = family.solve_inverse(fw.points, chains)
        scale = max(1.0, characteristic_length(robot))
        off_branch = ~(np.nan_to_num(np.abs(inv.theta - th), nan=np.inf) <= 1e-9 * scale).all(-1)
        cond = conditioning(robot, fw.points, th, chains)
        singular = ~(cond.parallel > 1e-3) | ~(cond.serial > 1e-3)
        _raise_rows(
            UnreachableError,
            f"row(s) with driving variables outside the {what} robot's working range (a pose off "
            "its working branch, or a singular pose)",
            meas, per_row(off_branch | singular), poses(),
        )
    tools = [fw.points[sl].reshape(b.kind.n_poses, len(b), 3) for b, sl in zip(blocks, slices)]
    fr0 = None  # the first frame estimate: the rows that measure a tool position aligned by Kabsch
    if frame and meas.n_frame_rows:
        T_frame = np.concatenate([t[b.kind.frame_pose] for b, t in zip(blocks, tools) if b.kind.frame_pose is not None])
        fr0 = _kabsch(T_frame, meas.frame_pairs()[1])
    for i, (b, t) in enumerate(zip(blocks, tools)):
        extra = {} if rotary else {"family": family}  # a kind's checks in the robot's family
        for check in b.kind.robot_checks(b, t, chains, fr0 if b.kind.sees_frame else None, **extra):
            _raise_block(check.exc_type, check.what, meas, i, check.bad, check.detail, check.hint)
    limit = 0.25 * characteristic_length(robot) if max_deviation_mm is None else max_deviation_mm
    dev = [b.kind.deviation(b, t, fr0 if b.kind.sees_frame else None) for b, t in zip(blocks, tools)]
    _raise_rows(
        MeasurementError,
        f"row(s) more than {limit:.6g} mm from what the {what} robot predicts for the commanded "
        "angles (max_deviation_mm)",
        meas, [d > limit for d in dev], [lambda r, d=d: f"{d[r]:.6g} mm off" for d in dev],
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


def _row_scores(r: NDArray[np.float64], meas: Measurements, s: float) -> list[NDArray[np.float64]]:
    """Each row's sum of squared residuals ``r`` over ``s**2``, one array per block of rows."""
    out, start = [], 0
    for b in meas.rows:
        k = b.kind.n_equations
        rr = r[start : start + k * len(b)].reshape(len(b), k)
        start += k * len(b)
        out.append(np.sum(rr * rr, axis=-1) / s**2 if s > 1e-150 else np.zeros(len(b)))  # noise-free: 0
    return out


def _parse_bounds(bounds: Mapping[str, tuple[float, float]] | None, fitted: list[str],
                  family=None) -> tuple[NDArray, NDArray]:
    lo = np.full(len(fitted), -np.inf)
    hi = np.full(len(fitted), np.inf)
    for key, (a, b) in (bounds or {}).items():
        names = resolve_names([key], frame=True, family=family) or []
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


def _structural(robot: DeltaRobot, meas: Measurements, frame: bool, cand: list[str],
                rtol: float) -> tuple[int, list[str]]:
    """The identification problem for 40 generic rows of each kind in ``meas``: its rank (the
    number of parameters the measurements could identify with enough rows) and the automatic
    base set (trimmed as :func:`_base_parameters` trims it) over ``cand``."""
    rng = np.random.default_rng(12345)
    n_poses = max([2] + [k.n_poses for k in meas.kinds])
    th = random_poses(robot.nominal(), 40 * n_poses, rng)
    generic = []
    for kind in meas.kinds:
        poses = [th[40 * j : 40 * (j + 1)] for j in range(kind.n_poses)]
        generic.append(kind.generic_rows(robot, meas.of(kind), poses))
    gmeas = Measurements(rows=generic)
    model = _make_model(robot, gmeas, frame)
    full = _start_vector(robot, model, gmeas)
    gnames = model.full_names()
    names = [n for n in cand if n in gnames]
    idx = [gnames.index(n) for n in names]
    idf = _analyse(model.jacobian(full)[:, idx], model.position_effect(full)[idx], names, rtol,
                   _what(gmeas), _keep_weights(robot, names), trim=True)
    sv = idf.singular_values
    rank = int(np.sum(sv > rtol * sv[0])) if sv.size and sv[0] > 0 else 0
    return rank, idf.base


def _capped_note(meas: Measurements, fitted: Sequence[str], capped: Sequence[str]) -> str:
    """``'7 rows: fitted 6 of the 8 parameters more rows would fit; not fitted for want of rows:
    dangle_1, dangle_2'`` (the equations too when a row has more than one), or '' when nothing
    is capped."""
    if not capped:
        return ""
    n = sum(len(b) for b in meas.rows)
    eq = f" ({meas.n_equations} equations)" if meas.n_equations != n else ""
    return (f"{n} rows{eq}: fitted {len(fitted)} of the {len(fitted) + len(capped)} parameters more "
            f"rows would fit; not fitted for want of rows: {', '.join(capped)}")


def _need_message(p: int, meas: Measurements) -> str:
    kinds = list(MEASUREMENT_KINDS.values())
    return (
        f"{p} parameters to fit need more than {p} equations ("
        + ", ".join(f"{k.n_equations} per {k.name} row" for k in kinds) + "): at least "
        + ", or ".join(f"{p // k.n_equations + 1} {k.name} rows" for k in kinds) + "; got "
        + _and([f"{meas.n_rows(k)} {k.name}" for k in kinds]) + f" rows = {meas.n_equations} equations"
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
        except (ConvergenceError, ParameterError):
            # a trial step left the assembly mode or made an invalid robot (an angle error beyond
            # its bound, a non-positive length): trf shrinks its trust region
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





#: The degrees of freedom (equations - parameters) a capped automatic choice leaves by default:
#: one, the least that leaves a residual to estimate the noise and the standard errors from (and
#: what Klipper's DELTA_CALIBRATE leaves: 6 factors from 7 points). More costs parameters the rows
#: do see: on Klipper's 7 points of 50 simulated printers (benchmarks/bench_linear_probe.py
#: --capped-dof 1, 2, 3; docs/calibration.md) the median height error left was 0.0210, 0.0341 and
#: 0.0574 mm with the bed's tilts fitted, 0.0112, 0.0278 and 0.1431 mm with a level bed.
CAPPED_DOF: int = 1


def _capped_choice(Js: NDArray[np.float64], cand: list[str], reference: list[str], nuisance: list[str],
                   keep: NDArray[np.float64], count: int, floor: float) -> list[str]:
    """At most ``count`` of the ``reference`` parameters (the automatic base set) that the rows
    (the scaled Jacobian ``Js`` over ``cand``) see best: the kinds' own parameters of the
    reference first (a probe's bed plane: without it the robot's parameters would absorb the
    bed), then the most visible robot parameters beyond those chosen before them (a pivoted
    Gram-Schmidt, :func:`_pivoted_order`, with the family's preference ``keep``), then trimmed
    as the default base is (no direction of the choice at or below ``floor``). In ``cand``'s
    order."""
    ref = [cand.index(n) for n in reference if n in cand]
    first = [k for k, i in enumerate(ref) if cand[i] in nuisance]
    order = _pivoted_order(Js[:, ref], keep[ref], count, first=first, floor=floor)
    chosen = [ref[k] for k in order]
    fixed = _trimmed_base(Js, [i for i in range(len(cand)) if i not in chosen], keep, floor)
    return [n for i, n in enumerate(cand) if i not in fixed]


def _base_parameters(robot: DeltaRobot, meas: Measurements, model: _Model, full0: NDArray[np.float64],
                     fit: str | Iterable[str] | None, frame: bool, rtol: float,
                     capped_dof: int = CAPPED_DOF) -> tuple[list[str], list[int], Identifiability, tuple[str, ...]]:
    """The candidate parameters, their indices in the full vector, their identifiability at the
    start (whose base set is what :func:`calibrate` fits) and the parameters of the automatic
    base set not fitted for want of rows (empty unless capped). Raises when the rows are too few
    for an explicit ``fit``, when an explicit ``fit`` is rank-deficient (naming the
    combination), or when nothing is identifiable.

    The automatic choice (no ``fit``) on too few rows for its base set is capped instead of
    refused: the base set the rows would identify with enough of them (40 generic rows of each
    kind), cut to the ``equations - capped_dof`` parameters these rows see best
    (:func:`_capped_choice`)."""
    all_names = model.full_names()
    held = _held(meas)  # held at their start values (a level bed's tilts): never candidates
    own = [n for n in model.nuisance_names() if n not in held]
    explicit = resolve_names(fit, frame=frame, family=robot)
    if explicit is not None:
        explicit = explicit + own  # a kind's own parameters are always fitted
    cand = explicit or [n for n in all_names if n not in held]
    cidx = [all_names.index(n) for n in cand]
    if explicit is not None and len(explicit) >= meas.n_equations:
        raise MeasurementError(_need_message(len(explicit), meas))
    # only kinds that ask for it (a probe's few triggers, as a firmware fits them) are capped:
    # a capped fit of a few positions was measured worse than no calibration (3 rows of
    # paper-table2: 2.5-6.2 mm RMS model error against 4.3 mm for the nominal robot)
    capping = explicit is None and any(b.kind.capped_fit for b in meas.rows)
    short, reference = False, []
    if explicit is None and meas.n_equations <= len(cand):
        # the data may limit the rank: what the parameters need, from generic poses
        p_struct, reference = _structural(robot, meas, frame, cand, rtol)
        short = meas.n_equations <= p_struct
        if short and not capping:
            raise MeasurementError(_need_message(p_struct, meas))
    Jw0 = model.jacobian(full0)
    scale0 = model.position_effect(full0)[cidx]
    keep = _keep_weights(robot, cand)
    # the default base is trimmed to directions above the tolerance (a direction fitted below
    # it is noise: benchmarks/probe_fit_rtol.py); an explicit list is checked as it is given
    idf0 = _analyse(Jw0[:, cidx], scale0, cand, rtol, _what(meas), keep, trim=explicit is None)
    if explicit is not None and not idf0.full_rank:
        deps = "; ".join(f"{d.direction} ({d.acts_as})" for d in idf0.dependencies)
        raise ParameterError(
            f"the chosen parameters cannot all be identified from {_what(meas)} (rank "
            f"{idf0.rank} of {len(cand)}): unidentifiable combination(s): {deps}. Drop "
            f"{', '.join(idf0.fixed)} from the list, or leave the choice to the automatic base set"
        )
    if not idf0.base:
        raise ParameterError(f"no parameter can be identified from {_what(meas)}")
    if capping and (short or len(idf0.base) >= meas.n_equations):
        reference = reference if short else idf0.base
        needed = [n for n in reference if n in own]
        fewest = ", ".join(needed + ["one of the robot's parameters"])
        count = min(len(reference), meas.n_equations - capped_dof)
        if sum(len(b) for b in meas.rows) < 2:
            # one row (a position's 3 equations) is a single measurement: a fit through it has
            # no other row to check it against, so it is refused as before
            raise MeasurementError(_need_message(len(reference), meas))
        if count < len(needed) + 1:
            raise MeasurementError(
                f"{meas.n_equations} equations fit at most {max(count, 0)} parameters (leaving "
                f"{capped_dof} degree(s) of freedom), fewer than the {len(needed) + 1} the automatic "
                f"choice fits at least ({fewest}): "
                + _need_message(len(reference), meas))
        safe = np.where(scale0 > 0, scale0, 1.0)
        Js = Jw0[:, cidx] / safe
        smax = np.linalg.svd(Js, compute_uv=False)[0] if Js.size else 0.0
        w = keep if keep is not None else np.array([8.0 if n in own else 1.0 for n in cand])
        chosen = _capped_choice(Js, cand, reference, own, w, count, rtol * smax)
        if not set(needed) <= set(chosen) or not set(chosen) - set(own):
            raise MeasurementError(
                f"{_what(meas)} see too little for the fewest parameters the automatic choice fits "
                f"({fewest}): " + _need_message(len(reference), meas))
        idf0 = _analyse(Jw0[:, cidx], scale0, cand, rtol, _what(meas), keep,
                        fixed=[n for n in cand if n not in chosen])
        return cand, cidx, idf0, tuple(n for n in reference if n not in chosen)
    if len(idf0.base) >= meas.n_equations:
        raise MeasurementError(_need_message(len(idf0.base), meas))
    return cand, cidx, idf0, ()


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


def _outlier_scores(model: _Model, full: NDArray, fidx: NDArray, rtol: float,
                    outlier_probability: float) -> tuple[list[NDArray], list[NDArray]]:
    """Chi-square scores of the rows at ``full`` (studentized residuals over the noise level, one
    array per block of rows) and which rows exceed the ``1 - outlier_probability`` quantile (with
    as many degrees of freedom as a row has equations)."""
    from scipy.stats import chi2

    meas = model.meas
    r_all = _studentized(model, full, fidx, model.residuals(full), rtol)
    # noise level: MAD first, then the RMS of the rows that are not grossly off (efficient)
    scores = _row_scores(r_all, meas, _robust_scale(r_all))
    gross = meas.equation_mask([sc > chi2.ppf(1 - 1e-9, b.kind.n_equations) for sc, b in zip(scores, meas.rows)])
    s_rob = float(np.sqrt(np.mean(r_all[~gross] ** 2))) if (~gross).any() else 0.0
    scores = _row_scores(r_all, meas, s_rob)
    out = [sc > chi2.ppf(1.0 - outlier_probability, b.kind.n_equations) for sc, b in zip(scores, meas.rows)]
    return scores, out


def _covariance(J: NDArray[np.float64], effect: NDArray[np.float64], s2: float,
                rtol: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Covariance ``s2 (J^T J)^-1`` of the fitted parameters and their standard errors, from the SVD
    of ``J`` with each column scaled by its position ``effect`` (a direction whose singular value is
    below ``rtol`` times the largest gets an infinite variance)."""
    scale = np.where(effect > 0, effect, 1.0)
    U, sv, Vt = np.linalg.svd(J / scale, full_matrices=False)
    inv_sv2 = np.where(sv > rtol * sv[0], 1.0 / sv**2, np.inf)
    with np.errstate(invalid="ignore"):  # inf * 0 of an unidentified direction: nan, not a warning
        cov = (Vt.T * inv_sv2) @ Vt / np.outer(scale, scale) * s2
    return cov, np.sqrt(np.abs(np.diag(cov)))


#: The status of a parameter of the automatic base set left out for want of rows, and of a
#: kind's own parameter it holds (a level surface's tilts).
CAPPED_STATUS = "fixed: not fitted for want of rows"
HELD_STATUS = "fixed: held at its start value (a level surface)"


def _parameter_estimates(model: _Model, all_names: list[str], fitted: list[str], idf0: Identifiability,
                         full: NDArray, full0: NDArray, x: NDArray, lo: NDArray, hi: NDArray,
                         se: NDArray, capped: Sequence[str] = (),
                         held: Sequence[str] = ()) -> list[ParameterEstimate]:
    """One :class:`ParameterEstimate` per candidate parameter: fitted (standard error, what it
    estimates, whether it lies on a bound), fixed for want of rows (``capped``), held by its
    kind (``held``), fixed as not identifiable, or fixed as not selected."""
    fixed_reason = {d.fixed: d for d in idf0.dependencies}
    est_text = idf0.estimates
    params = []
    parameter_unit = model.unit
    for n in all_names:
        k = all_names.index(n)
        if n in fitted:
            j = fitted.index(n)
            at_b = bool(np.isclose(x[j], lo[j]) or np.isclose(x[j], hi[j]))
            params.append(ParameterEstimate(n, parameter_unit(n), float(full[k]), float(full0[k]), float(se[j]),
                                            "fitted", est_text.get(n, n), at_b))
        elif n in capped or n in held:
            params.append(ParameterEstimate(n, parameter_unit(n), float(full[k]), float(full0[k]), math.nan,
                                            CAPPED_STATUS if n in capped else HELD_STATUS, n))
        elif n in fixed_reason:
            d = fixed_reason[n]
            params.append(ParameterEstimate(n, parameter_unit(n), float(full[k]), float(full0[k]), math.nan,
                                            f"fixed: not identifiable ({d.acts_as})", n))
        else:
            params.append(ParameterEstimate(n, parameter_unit(n), float(full[k]), float(full0[k]), math.nan,
                                            "fixed: not selected", n))
    return params


def _unweighted(r: NDArray[np.float64], meas: Measurements) -> dict[str, NDArray[np.float64]]:
    """Weighted residuals back in mm: ``(n, n_equations)`` per kind (by name)."""
    out, start = {}, 0
    for b in meas.rows:
        k = b.kind.n_equations
        out[b.kind.name] = r[start : start + k * len(b)].reshape(len(b), k) * b.sigma[:, None]
        start += k * len(b)
    return out


def _outlier_rows(meas: Measurements, after: dict[str, NDArray], scores: list[NDArray],
                  out: list[NDArray]) -> list[Outlier]:
    """The flagged rows with their residual (mm) after the fit and their score."""
    return [
        Outlier(b.labels[i], b.kind.name, int(i), float(np.linalg.norm(after[b.kind.name][i])), float(sc[i]))
        for b, sc, o in zip(meas.rows, scores, out)
        for i in np.flatnonzero(o)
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
    rtol: float | None = None,
    outlier_probability: float = 1e-4,
    refit_inliers: bool = True,
    max_deviation_mm: float | None = None,
    max_nfev: int = 200,
    capped_dof: int = CAPPED_DOF,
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
        candidates; on rows too few for it, the ``equations - capped_dof`` of its members the
        rows see best (the kinds' own parameters first, then by visibility: a pivoted
        Gram-Schmidt of the column-scaled Jacobian), the others reported in
        :attr:`CalibrationResult.capped`. An explicit list that the measurements cannot
        separate raises :class:`~deltacomp.ParameterError` naming the combination; one with as
        many parameters as equations (or more) raises :class:`MeasurementError`.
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
    rtol : float, optional
        Numerical-rank tolerance of the identifiability analysis: the base set leaves out the
        directions whose scaled singular value is below ``rtol`` times the largest. Default
        1e-8, or without rows that measure tool positions the largest ``fit_rtol`` of the
        rows' kinds (3e-3 with probe rows). For a linear Delta the automatic base set is also
        trimmed until its own weakest direction is above the tolerance (a direction fitted
        below it is noise; ``docs/calibration.md``); the result's ``identifiability`` is the
        analysis at the solution with the fitted base set.
    outlier_probability : float
        Probability that an ordinary row is flagged as an outlier (default 1e-4: a row needs a
        residual of about 4.6 sigma per coordinate, 3.9 sigma for a distance).
    max_deviation_mm : float, optional
        Rows farther than this from the start robot's prediction are rejected as bad input
        (default a quarter of the driving-arm length).
    max_nfev : int
        Residual evaluations per least-squares pass.
    capped_dof : int
        The degrees of freedom (equations - fitted parameters) a capped automatic choice
        leaves, at least 1 (default :data:`CAPPED_DOF`).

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
    if (isinstance(outlier_probability, bool)
            or not isinstance(outlier_probability, (int, float, np.integer, np.floating))
            or not 0.0 < float(outlier_probability) < 1.0):
        raise ParameterError("outlier_probability: expected a probability strictly between 0 and 1 "
                             f"(e.g. 1e-4), got {outlier_probability!r}")
    outlier_probability = float(outlier_probability)
    if isinstance(capped_dof, bool) or not isinstance(capped_dof, (int, np.integer)) or capped_dof < 1:
        raise ParameterError(f"capped_dof: expected a whole number >= 1, got {capped_dof!r}")
    if measurements.n_equations == 0:
        raise MeasurementError("no measurement rows")
    if rtol is None:
        # rows that measure tool positions see every direction that moves the tool: a kind's
        # faint directions are then seen well enough, and its larger tolerance would drop some
        locating = any(k.frame_pose is not None for k in measurements.kinds)
        rtol = 1e-8 if locating else max([1e-8] + [k.fit_rtol for k in measurements.kinds])
    elif not (isinstance(rtol, (int, float, np.floating)) and 0.0 < float(rtol) < 1.0):
        raise ParameterError(f"rtol: expected a number strictly between 0 and 1, got {rtol!r}")
    _validate(robot, measurements, frame, max_deviation_mm)
    model = _make_model(robot, measurements, frame)
    full0 = _start_vector(robot, model, measurements)
    all_names = model.full_names()
    cand, cidx, idf0, capped = _base_parameters(robot, measurements, model, full0, fit, frame, rtol,
                                                int(capped_dof))
    fitted = idf0.base
    fidx = np.array([all_names.index(n) for n in fitted])
    lo, hi = _parse_bounds(bounds, fitted, robot)

    rows = [np.ones(len(b), bool) for b in measurements.rows]
    ls = _LeastSquares(model, full0, fidx, lo, hi, max_nfev, measurements.equation_mask(rows))
    x0 = np.clip(full0[fidx], lo, hi)
    r_before = model.residuals(ls.expand(x0))
    if loss == "linear":
        sol = ls.run(x0, "linear", 1.0)
        x, used_scale, converged, messages = sol.x, math.nan, sol.status > 0, [sol.message]
    else:
        x, used_scale, converged, messages = _robust_passes(ls, x0, loss, f_scale, r_before)
    scores, out = _outlier_scores(model, ls.expand(x), fidx, rtol, outlier_probability)
    if loss != "linear" and refit_inliers and any(o.any() for o in out):
        rows = [~o for o in out]
        ls.mask = measurements.equation_mask(rows)
        if len(fitted) >= int(ls.mask.sum()):
            raise MeasurementError(
                f"after removing {sum(int(o.sum()) for o in out)} outlier row(s) too few rows remain: "
                + _need_message(len(fitted), measurements.select(rows))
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
    # the base set is chosen already (at rtol): its covariance only guards against rounding
    cov, se = _covariance(J_all[mask][:, fidx], model.position_effect(full)[fidx], s2, min(rtol, 1e-8))
    # what the solution's rows identify, with the base set the fit used (chosen at the start):
    # the dependencies are written in the fitted parameters, never against one of them
    idf = _analyse(J_all[mask][:, cidx], model.position_effect(full)[cidx], cand, rtol, _what(measurements),
                   _keep_weights(robot, cand), fixed=idf0.fixed)
    idf = replace(idf, blind=_blind_directions(model, full, cand, 0.01))
    # ---- assemble
    before = _unweighted(r_before, measurements)
    after = _unweighted(model.residuals(full), measurements)
    kinds = measurements.kinds
    return CalibrationResult(
        robot=model.robot_with(full),
        start=robot,
        frame=model.frame(full),
        parameters=_parameter_estimates(model, all_names, fitted, idf0, full, full0, x, lo, hi, se, capped,
                                        _held(measurements)),
        fitted=list(fitted),
        covariance=cov,
        identifiability=idf,
        residual_std=math.sqrt(s2) if dof > 0 else math.nan,
        dof=dof,
        before=ResidualStats.of(kinds, list(before.values())),
        after=ResidualStats.of(kinds, [a[r] for a, r in zip(after.values(), rows)]),
        before_residuals_mm=before,
        residuals_mm=after,
        outliers=_outlier_rows(measurements, after, scores, out),
        loss=loss,
        f_scale=used_scale,
        converged=bool(converged),
        message="; ".join(dict.fromkeys(messages)),
        nfev=ls.nfev,
        capped=capped,
        capped_note=_capped_note(measurements, fitted, capped),
    )
