"""The result of :func:`~deltacomp.calibration.calibrate`: every parameter's estimate, the
residual statistics, the outlier rows, and the JSON report."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import DeltaRobot, ErrorParams
from ._json import _json_safe
from .frame import InstrumentFrame
from .identify import Identifiability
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
        ``'fitted'``, ``'fixed: not identifiable (...)'`` or ``'fixed: not selected'``.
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
    """Residual summary: 3-D residual norm of position rows and absolute error of distance rows.

    Attributes
    ----------
    position_rms_mm, position_max_mm : float
        RMS and max over position rows of ``|predicted - measured|`` (NaN without positions).
    distance_rms_mm, distance_max_mm : float
        The same for distance rows.
    """

    position_rms_mm: float
    position_max_mm: float
    distance_rms_mm: float
    distance_max_mm: float

    @classmethod
    def from_residuals(cls, pos: NDArray, dist: NDArray) -> "ResidualStats":
        pn = np.linalg.norm(pos, axis=-1) if len(pos) else np.zeros(0)
        da = np.abs(dist)

        def rms(v):
            return float(np.sqrt(np.mean(v * v))) if v.size else math.nan

        return cls(rms(pn), float(pn.max()) if pn.size else math.nan, rms(da),
                   float(da.max()) if da.size else math.nan)

    def to_dict(self) -> dict[str, float | None]:
        return {k: (None if math.isnan(v) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class Outlier:
    """A measurement row whose residual is improbable under the fitted noise level.

    Attributes
    ----------
    row : str
        Where it came from (file, data row, line).
    kind : str
        ``'position'`` or ``'distance'``.
    index : int
        0-based index among the rows of its kind.
    residual_mm : float
        ``|predicted - measured|`` at the fit.
    score : float
        Sum of squared residuals over the robust noise variance (chi-square with 3 or 1 degrees
        of freedom for an ordinary row).
    """

    row: str
    kind: str
    index: int
    residual_mm: float
    score: float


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
    position_residuals_mm : ndarray, (n, 3)
        ``predicted - measured`` after the fit.
    distance_residuals_mm : ndarray, (m,)
    outliers : list of Outlier
    loss : str
    f_scale : float
        The robust loss's scale (weighted residual units) used in the last robust pass.
    converged : bool
    message : str
    nfev : int
        Residual evaluations over all passes.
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
    before_position_residuals_mm: NDArray[np.float64]
    before_distance_residuals_mm: NDArray[np.float64]
    position_residuals_mm: NDArray[np.float64]
    distance_residuals_mm: NDArray[np.float64]
    outliers: list[Outlier]
    loss: str
    f_scale: float
    converged: bool
    message: str
    nfev: int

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

    def base_values(self, errors: ErrorParams | ArrayLike, frame_params: ArrayLike | None = None) -> NDArray[np.float64]:
        """What the fitted parameters would be for another parameter vector, e.g. the true one
        of a simulation: ``errors`` moved along the unidentifiable directions until every fixed
        parameter has its start value. In the order of :attr:`fitted`.

        ``frame_params`` are the frame's internal parameters (default: those identified).
        """
        e = errors.as_vector() if isinstance(errors, ErrorParams) else np.asarray(errors, float)
        names = self.identifiability.names
        all_names = parameter_candidates(self.frame is not None)
        full = e.copy()
        if self.frame is not None:
            fp = self.frame.params if frame_params is None else np.asarray(frame_params, float)
            full = np.concatenate([e, fp])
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

        def fmt(s: ResidualStats) -> str:
            parts = []
            if not math.isnan(s.position_rms_mm):
                parts.append(f"positions RMS {s.position_rms_mm:.4g} mm, max {s.position_max_mm:.4g} mm")
            if not math.isnan(s.distance_rms_mm):
                parts.append(f"distances RMS {s.distance_rms_mm:.4g} mm, max {s.distance_max_mm:.4g} mm")
            return "; ".join(parts)

        lines.append(f"residual before: {fmt(self.before)}")
        lines.append(f"residual after:  {fmt(self.after)}")
        for d in idf.dependencies:
            lines.append(f"not identifiable: {d.direction} ({d.acts_as}); {d.fixed} fixed")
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
