"""The result of :func:`~deltacomp.calibration.calibrate`: every parameter's estimate, the
residual statistics, the outlier rows, and the JSON report."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import DeltaRobot, ErrorParams
from ._json import _json_safe
from .frame import InstrumentFrame
from .identify import Identifiability
from .kinds import DISTANCE, MEASUREMENT_KINDS, POSITION, MeasurementKind
from .model import parameter_candidates

__all__ = ["ParameterEstimate", "ResidualStats", "Outlier", "CalibrationResult"]


@dataclass(frozen=True)
class ParameterEstimate:
    """One parameter of a calibration.

    Attributes
    ----------
    name, unit : str
        e.g. ``'da_2'``, ``'mm'``.
    estimate, start : float
        Fitted value (or the start value if not fitted) and start value, in ``unit``.
    std_error : float
        Standard error (NaN if not fitted).
    status : str
        ``'fitted'``, ``'fixed: not identifiable (...)'``, ``'fixed: not selected'``,
        ``'fixed: not fitted for want of rows'`` (a member of the automatic base set left out
        because the rows are too few: :attr:`CalibrationResult.capped`) or ``'fixed: held at
        its start value (a level surface)'`` (a probe surface's tilt with
        :attr:`~deltacomp.calibration.ProbeSetup.level`).
    estimates : str
        What a fitted value stands for when fixed parameters fold into it (``'da_2 + Re_2'``);
        the name itself otherwise.
    at_bound : bool
        The estimate lies on a bound (its standard error is then only indicative).
    """

    name: str
    unit: str
    estimate: float
    start: float
    std_error: float
    status: str
    estimates: str
    at_bound: bool = False

    @property
    def fitted(self) -> bool:
        return self.status == "fitted"


@dataclass(frozen=True)
class ResidualStats:
    """Residual summary by measurement kind: RMS and max over a kind's rows of the size of the
    row's residual (the 3-D residual norm of a position row, the absolute error of a distance row).

    Attributes
    ----------
    by_kind : dict of str to (float, float)
        ``(rms_mm, max_mm)`` by kind name, for every registered kind and every kind of the rows
        (NaN without rows of the kind), in registry order.

    The built-in kinds' are also ``position_rms_mm, position_max_mm, distance_rms_mm,
    distance_max_mm``.
    """

    by_kind: dict[str, tuple[float, float]]

    @classmethod
    def of(cls, kinds: Sequence[MeasurementKind], residuals: Sequence[NDArray]) -> "ResidualStats":
        """From the residuals ``(n, n_equations)`` mm of the rows of each of ``kinds``."""
        def rms(v):
            return float(np.sqrt(np.mean(v * v))) if v.size else math.nan

        stats = {name: (math.nan, math.nan) for name in MEASUREMENT_KINDS}
        for kind, r in zip(kinds, residuals):
            e = kind.row_error(r) if len(r) else np.zeros(0)
            stats[kind.name] = (rms(e), float(e.max()) if e.size else math.nan)
        return cls(stats)

    @classmethod
    def from_residuals(cls, pos: NDArray, dist: NDArray) -> "ResidualStats":
        """From position residuals ``(n, 3)`` and distance residuals ``(m,)`` mm."""
        return cls.of([POSITION, DISTANCE], [np.asarray(pos).reshape(-1, 3), np.asarray(dist).reshape(-1, 1)])

    def rms_mm(self, kind: MeasurementKind | str) -> float:
        return self.by_kind.get(kind if isinstance(kind, str) else kind.name, (math.nan, math.nan))[0]

    def max_mm(self, kind: MeasurementKind | str) -> float:
        return self.by_kind.get(kind if isinstance(kind, str) else kind.name, (math.nan, math.nan))[1]

    position_rms_mm = property(lambda self: self.rms_mm(POSITION))
    position_max_mm = property(lambda self: self.max_mm(POSITION))
    distance_rms_mm = property(lambda self: self.rms_mm(DISTANCE))
    distance_max_mm = property(lambda self: self.max_mm(DISTANCE))

    def describe(self) -> str:
        """``'positions RMS 0.01 mm, max 0.02 mm; distances RMS ...'`` over the kinds with rows."""
        return "; ".join(
            f"{MEASUREMENT_KINDS[name].plural if name in MEASUREMENT_KINDS else name} RMS {r:.4g} mm, max {m:.4g} mm"
            for name, (r, m) in self.by_kind.items() if not math.isnan(r)
        )

    def to_dict(self) -> dict[str, float | None]:
        out: dict[str, float | None] = {}
        for name, (r, m) in self.by_kind.items():
            out[f"{name}_rms_mm"] = None if math.isnan(r) else r
            out[f"{name}_max_mm"] = None if math.isnan(m) else m
        return out


@dataclass(frozen=True)
class Outlier:
    """A measurement row whose residual is improbable under the fitted noise level.

    Attributes
    ----------
    row : str
        Where it came from (file, data row, line).
    kind : str
        The name of its measurement kind (``'position'``, ``'distance'``).
    index : int
        0-based index among the rows of its kind.
    residual_mm : float
        ``|predicted - measured|`` at the fit.
    score : float
        Sum of squared residuals over the robust noise variance (chi-square with as many degrees
        of freedom as the row has equations, 3 or 1, for an ordinary row).
    """

    row: str
    kind: str
    index: int
    residual_mm: float
    score: float


def _residuals_of(residuals: dict[str, NDArray[np.float64]], kind: MeasurementKind) -> NDArray[np.float64]:
    r = residuals.get(kind.name, np.zeros((0, kind.n_equations)))
    return r.reshape((len(r),) + kind.value_shape)


@dataclass(frozen=True)
class CalibrationResult:
    """Result of :func:`calibrate`.

    Attributes
    ----------
    robot : DeltaRobot
        The calibrated robot (nominal geometry of the start robot, identified ``errors``).
    start : DeltaRobot
    frame : InstrumentFrame or None
        The identified instrument frame (``frame=True``).
    parameters : list of ParameterEstimate
        Every candidate parameter (the registry's N_PARAMS, plus 6 with the frame).
    fitted : list of str
    covariance : ndarray, (len(fitted), len(fitted))
        Of the fitted parameters (mm, rad), from ``s^2 (J^T J)^-1`` on the inlier rows.
    identifiability : Identifiability
        At the solution, over the candidate parameters.
    residual_std : float
        ``s``: sqrt of the residual variance (weighted residuals, i.e. in units of sigma; in mm
        when no sigma is given).
    dof : int
        Degrees of freedom ``equations - fitted`` (inlier rows).
    before, after : ResidualStats
        Residuals of the start robot (with the first frame alignment) over all rows, and of the
        calibrated one over the rows of the final fit (outlier rows left out by a robust loss).
    residuals_mm : dict of str to ndarray
        ``predicted - measured`` after the fit, ``(n, n_equations)`` mm by kind name (in the
        order of the measurements' blocks); ``before_residuals_mm`` the same for the start.
    position_residuals_mm : ndarray, (n, 3)
        The position rows' (also ``before_position_residuals_mm``).
    distance_residuals_mm : ndarray, (m,)
        The distance rows' (also ``before_distance_residuals_mm``).
    outliers : list of Outlier
    loss : str
    f_scale : float
        The robust loss's scale (weighted residual units) used in the last robust pass.
    converged : bool
    message : str
    nfev : int
        Residual evaluations over all passes.
    capped : tuple of str
        The members of the automatic base set not fitted because the rows are too few for all
        of them (the fit kept the ones the rows see best, leaving ``capped_dof`` degrees of
        freedom); empty when nothing was capped (always with an explicit ``fit``). Their
        estimates are their start values.
    capped_note : str
        One line saying so: ``'7 rows: fitted 6 of the 8 parameters more rows would fit; not
        fitted for want of rows: dangle_1, dangle_2'`` ('' when nothing was capped).
    """

    robot: DeltaRobot
    start: DeltaRobot
    frame: InstrumentFrame | None
    parameters: list[ParameterEstimate]
    fitted: list[str]
    covariance: NDArray[np.float64]
    identifiability: Identifiability
    residual_std: float
    dof: int
    before: ResidualStats
    after: ResidualStats
    before_residuals_mm: dict[str, NDArray[np.float64]]
    residuals_mm: dict[str, NDArray[np.float64]]
    outliers: list[Outlier]
    loss: str
    f_scale: float
    converged: bool
    message: str
    nfev: int
    capped: tuple[str, ...] = ()
    capped_note: str = ""

    # the built-in kinds' residuals in their own shapes ((n, 3) and (m,); empty without such rows)
    position_residuals_mm = property(lambda self: _residuals_of(self.residuals_mm, POSITION))
    distance_residuals_mm = property(lambda self: _residuals_of(self.residuals_mm, DISTANCE))
    before_position_residuals_mm = property(lambda self: _residuals_of(self.before_residuals_mm, POSITION))
    before_distance_residuals_mm = property(lambda self: _residuals_of(self.before_residuals_mm, DISTANCE))

    def parameter(self, name: str) -> ParameterEstimate:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def estimate_vector(self) -> NDArray[np.float64]:
        """Fitted values, in the order of :attr:`fitted`."""
        return np.array([self.parameter(n).estimate for n in self.fitted])

    def std_errors(self) -> NDArray[np.float64]:
        return np.array([self.parameter(n).std_error for n in self.fitted])

    def base_values(self, errors: ErrorParams | ArrayLike, frame_params: ArrayLike | None = None,
                    nuisance: Mapping[str, float] | None = None) -> NDArray[np.float64]:
        """What the fitted parameters would be for another parameter vector, e.g. the true one
        of a simulation: ``errors`` moved along the unidentifiable directions until every fixed
        parameter has its start value. In the order of :attr:`fitted`.

        ``frame_params`` are the frame's internal parameters (default: those identified);
        ``nuisance`` the values of the measurement kinds' own parameters by name (a probe's
        ``surface_bed_height_mm``...; default: those identified).
        """
        e = errors.as_vector() if hasattr(errors, "as_vector") else np.asarray(errors, float)
        names = self.identifiability.names
        all_names = [p.name for p in self.parameters]  # the full vector's order
        full = e.copy()
        if self.frame is not None:
            fp = self.frame.params if frame_params is None else np.asarray(frame_params, float)
            full = np.concatenate([e, fp])
        # the kinds' own parameters (a probe's surfaces): given by name, else those identified
        own = all_names[len(full):]
        given = dict(nuisance or {})
        unknown = sorted(set(given) - set(own))
        if unknown:
            raise KeyError(f"not a parameter of the measurement kinds: {', '.join(unknown)}")
        full = np.concatenate([full, [given.get(n, self.parameter(n).estimate) for n in own]])
        start = {p.name: p.start for p in self.parameters}
        v = np.array([full[all_names.index(n)] for n in names])
        fixed = self.identifiability.fixed
        if fixed:
            fi = [names.index(f) for f in fixed]
            z = np.array([start[f] for f in fixed]) - v[fi]
            v = v + self.identifiability.null_space @ z
        return np.array([v[names.index(n)] for n in self.fitted])

    def summary(self) -> str:
        """A few lines for a terminal."""
        idf = self.identifiability
        lines = [
            f"fitted {len(self.fitted)} parameters ({idf.rank} identifiable of {len(idf.names)}; "
            f"condition number {idf.condition_number:.4g}); loss {self.loss}; "
            f"{'converged' if self.converged else 'NOT converged'}: {self.message}",
        ]

        if self.capped_note:
            lines.append(self.capped_note)
        held = [p.name for p in self.parameters if p.status.startswith("fixed: held")]
        if held:
            lines.append(f"held at their start values (a level surface): {', '.join(held)}")
        lines.append(f"residual before: {self.before.describe()}")
        lines.append(f"residual after:  {self.after.describe()}")
        # exact dependencies are short (r2 as -r1, dd as a surface's height); a long one is a
        # faint direction fixed by the rank tolerance: counted here, written out in the report.
        # A parameter left out for want of rows is said above, not as unidentifiable.
        deps = [d for d in idf.dependencies if d.fixed not in self.capped]
        short = [d for d in deps if len(d.coefficients) <= 4]
        # capped: these rows leave more undetermined than the kind can never see (more rows
        # separate some), so the dependencies are theirs, not the measurement kind's
        what = ("not determined by these rows" if self.capped else "not identifiable")
        for d in short:
            lines.append(f"{what}: {d.direction} ({d.acts_as}); {d.fixed} fixed")
        if len(short) < len(deps):
            lines.append(f"{what}: {len(deps) - len(short)} more combinations, seen "
                         f"too faintly (rank tolerance {idf.rtol:g}), fixed at their start: "
                         + ", ".join(d.fixed for d in deps if d not in short) + " (the report has them)")
        for b in idf.invisible[:8]:
            lines.append(f"invisible (moves the tool, not the readings): {b.describe()}")
        for b in idf.nearly_invisible[:8]:
            lines.append(f"nearly invisible (moves the tool, hardly the readings): {b.describe()}")
        if self.outliers:
            lines.append(f"{len(self.outliers)} outlier row(s): " + "; ".join(
                f"{o.row} ({o.residual_mm:.4g} mm)" for o in self.outliers[:10]
            ) + (" ..." if len(self.outliers) > 10 else ""))
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The JSON report: every parameter, identifiability, residuals, outliers."""
        return _json_safe({
            "parameters": [
                {"name": p.name, "unit": p.unit, "estimate": p.estimate, "start": p.start,
                 "std_error": p.std_error, "status": p.status, "estimates": p.estimates,
                 "at_bound": p.at_bound}
                for p in self.parameters
            ],
            "fitted": list(self.fitted),
            "capped": list(self.capped),
            "capped_note": self.capped_note,
            "identifiability": self.identifiability.to_dict(),
            "frame": None if self.frame is None else self.frame.to_dict(),
            "residual_std": self.residual_std,
            "dof": self.dof,
            "residuals_before": self.before.to_dict(),
            "residuals_after": self.after.to_dict(),
            "outliers": [o.__dict__ for o in self.outliers],
            "loss": self.loss,
            "f_scale": self.f_scale,
            "converged": self.converged,
            "message": self.message,
            "nfev": self.nfev,
        })
