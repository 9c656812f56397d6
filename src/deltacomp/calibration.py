"""Calibration: identify the error parameters of an actual robot from measurements.

A user measures the tool of the real robot (laser tracker, CMM, ball bar) at commanded driving
angles and wants the :class:`~deltacomp.geometry.ErrorParams` that explain the measurements, so that
``deltacomp compensate --robot CALIBRATED.toml`` can correct the angles. This module

* reads and validates measurements (:func:`read_measurements`, :class:`Measurements`): 3-D tool
  positions ``theta1_deg,theta2_deg,theta3_deg,x_mm,y_mm,z_mm[,sigma_mm]`` and distances between
  the tool positions of two poses ``thetaA1_deg..thetaA3_deg,thetaB1_deg..thetaB3_deg,
  distance_mm[,sigma_mm]``;
* computes what the measurements can identify (:func:`identifiability`): the SVD of the
  column-scaled identification Jacobian, its numerical rank and condition number, and every
  unidentifiable direction written with parameter names, with a base (identifiable) parameter set
  chosen automatically;
* fits the base parameters by nonlinear least squares (:func:`calibrate`,
  ``scipy.optimize.least_squares`` with the analytic Jacobian
  :func:`~deltacomp.error_models.parameter_jacobian`), optionally with a rigid transform between the
  instrument's frame and the robot's (6 parameters), bounds, and a robust loss whose outlier rows
  are named; standard errors come from the Jacobian and the residual variance;
* plans well-conditioned measurement poses (:func:`plan_poses`) and simulates measurements
  (:func:`simulate_positions`, :func:`simulate_distances`) for tests and examples.

Measurement model
-----------------
A position row ``k`` predicts ``m_k = F(T(theta_k; e))`` where ``T`` is the exact forward kinematics
of the robot with errors ``e`` and ``F`` is the identity or the instrument frame
``F(p) = R0 Rx(rx) Rz(rz) (Ry(ry) p + t)`` (``R0``: a fixed rotation found by aligning the
measured points with the start robot's, so that ``rx, ry, rz`` are small corrections; this order
makes ``ry`` act exactly like a common change of the three ``dalpha_i`` and ``t_y`` exactly like
``-dd``). A distance row predicts ``|T(theta_A) - T(theta_B)|``, which no rigid transform changes.
Residuals are divided by ``sigma_mm`` (default 1 mm: only the ratios between rows matter, the
residual variance scales the standard errors).

Column scaling
--------------
Each parameter's column is divided by its *position effect*: the RMS over the measured poses of
``|dT/de_k|`` (mm per mm or per rad). One scaled unit of every parameter thus moves the tool by
1 mm RMS, which makes the singular values comparable between mm and rad parameters and keeps a
parameter that moves the tool but not the measured quantity (``dd`` for distances) at a zero
column instead of rescaling rounding noise to unit norm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .error_models import parameter_jacobian, parameter_units
from .exceptions import (
    ConvergenceError,
    InputFileError,
    ParameterError,
    UnreachableError,
)
from .geometry import PER_CHAIN_SOURCES, DeltaRobot, ErrorParams
from .io import CsvTable, read_csv
from .kinematics import (
    DEFAULT_MAX_AMPLIFICATION,
    FORWARD_REASONS,
    amplification,
    as_batch3,
    conditioning,
    describe_chain_reasons,
    rot,
    solve_forward,
    solve_inverse,
)

__all__ = [
    "POSITION_COLUMNS",
    "DISTANCE_COLUMNS",
    "FRAME_NAMES",
    "LOSSES",
    "MeasurementError",
    "Measurements",
    "read_measurements",
    "measurements_from_table",
    "parameter_candidates",
    "parameter_unit",
    "resolve_names",
    "InstrumentFrame",
    "Dependency",
    "Identifiability",
    "identifiability",
    "ParameterEstimate",
    "ResidualStats",
    "Outlier",
    "CalibrationResult",
    "calibrate",
    "Workspace",
    "random_poses",
    "PosePlan",
    "PairPlan",
    "plan_poses",
    "plan_pairs",
    "random_pairs",
    "SimulatedMeasurements",
    "simulate_positions",
    "simulate_distances",
]

THETA_COLUMNS = ["theta1_deg", "theta2_deg", "theta3_deg"]
POINT_COLUMNS = ["x_mm", "y_mm", "z_mm"]
#: Columns of a position measurement file (``sigma_mm`` optional).
POSITION_COLUMNS = THETA_COLUMNS + POINT_COLUMNS
THETA_A_COLUMNS = ["thetaA1_deg", "thetaA2_deg", "thetaA3_deg"]
THETA_B_COLUMNS = ["thetaB1_deg", "thetaB2_deg", "thetaB3_deg"]
#: Columns of a distance measurement file (``sigma_mm`` optional).
DISTANCE_COLUMNS = THETA_A_COLUMNS + THETA_B_COLUMNS + ["distance_mm"]
#: Names of the instrument-frame parameters (translation mm, rotation rad).
FRAME_NAMES: tuple[str, ...] = ("frame_tx", "frame_ty", "frame_tz", "frame_rx", "frame_ry", "frame_rz")
FRAME_UNITS: tuple[str, ...] = ("mm", "mm", "mm", "rad", "rad", "rad")
#: Loss functions of :func:`calibrate` (those of ``scipy.optimize.least_squares``).
LOSSES: tuple[str, ...] = ("linear", "soft_l1", "huber")

_ERROR_NAMES: tuple[str, ...] = tuple(ErrorParams.vector_names())
_ERROR_UNITS: tuple[str, ...] = tuple(parameter_units())
_MAX_LISTED = 5
# Which parameter to fix first when a set of parameters cannot be separated: the clearance terms
# (they act exactly like the dimension errors), the moving-platform radius (only r1 - r2 counts),
# then what a frame or a distance cannot see (dd, the common chain rotation: chain 1 defines X).
_FIX_PREFERENCE: tuple[str, ...] = (
    tuple(f"{s}_{i}" for s in ("dr2", "Re", "rho") for i in (1, 2, 3))
    + ("dd", "dalpha_1", "dalpha_2", "dalpha_3")
    + tuple(f"{s}_{i}" for s in ("dr1", "da", "dc", "dtheta") for i in (1, 2, 3))
    + FRAME_NAMES
)


class MeasurementError(InputFileError):
    """A measurement row is invalid (non-finite value, bad sigma, too few rows); the message
    names the rows."""


# =========================================================================== measurements
def _labels(n: int, source: str) -> tuple[str, ...]:
    return tuple(f"{source} row {k + 1}" for k in range(n))


@dataclass(frozen=True)
class Measurements:
    """Position and/or distance measurements of a robot (mm and rad).

    Attributes
    ----------
    theta : ndarray, (n, 3), rad
        Commanded driving angles of the position rows.
    points : ndarray, (n, 3), mm
        Measured tool positions (robot frame, or the instrument's frame with ``frame=True``).
    sigma : ndarray, (n,), mm
        Standard deviation of each coordinate of each position row.
    theta_a, theta_b : ndarray, (m, 3), rad
        Commanded angles of the two poses of each distance row.
    distance : ndarray, (m,), mm
        Measured distance between the two tool positions.
    distance_sigma : ndarray, (m,), mm
    position_labels, distance_labels : tuple of str
        Where each row came from (``'meas.csv: data row 3 (line 5)'``), used in every message.
    """

    theta: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    points: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    sigma: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    theta_a: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    theta_b: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    distance: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    distance_sigma: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    position_labels: tuple[str, ...] = ()
    distance_labels: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        def arr(name: str, rows: int | None, width: int | None, default=None) -> NDArray[np.float64]:
            a = np.array(getattr(self, name), dtype=np.float64)
            if default is not None and a.size == 0 and rows:
                a = np.full(rows, default)
            if default is not None and a.ndim == 0:
                a = np.full(rows or 0, float(a))
            want = (rows if rows is not None else "n",) + ((width,) if width else ())
            ok = a.ndim == len(want) and (width is None or a.shape[-1] == width) and (
                rows is None or a.shape[0] == rows)
            if not ok:
                shape = "(" + ", ".join(map(str, want)) + ("," if len(want) == 1 else "") + ")"
                raise MeasurementError(f"{name}: expected shape {shape}, got {a.shape}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
            return a

        n = len(arr("theta", None, 3))
        arr("points", n, 3)
        arr("sigma", n, None, default=1.0)
        m = len(arr("theta_a", None, 3))
        arr("theta_b", m, 3)
        arr("distance", m, None)
        arr("distance_sigma", m, None, default=1.0)
        if not self.position_labels:
            object.__setattr__(self, "position_labels", _labels(n, "positions"))
        if not self.distance_labels:
            object.__setattr__(self, "distance_labels", _labels(m, "distances"))
        if len(self.position_labels) != n or len(self.distance_labels) != m:
            raise MeasurementError("one label per measurement row is needed")
        self._check_values()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_positions(
        cls,
        theta: ArrayLike,
        points: ArrayLike,
        sigma: ArrayLike | None = None,
        labels: Sequence[str] | None = None,
    ) -> "Measurements":
        """Position rows: commanded ``theta (n, 3)`` rad, measured ``points (n, 3)`` mm."""
        th = np.asarray(theta, dtype=float)
        return cls(
            theta=th,
            points=points,
            sigma=np.ones(len(th)) if sigma is None else np.broadcast_to(np.asarray(sigma, float), th.shape[:1]),
            position_labels=tuple(labels) if labels is not None else (),
        )

    @classmethod
    def from_distances(
        cls,
        theta_a: ArrayLike,
        theta_b: ArrayLike,
        distance: ArrayLike,
        sigma: ArrayLike | None = None,
        labels: Sequence[str] | None = None,
    ) -> "Measurements":
        """Distance rows: the tool positions of poses ``theta_a`` and ``theta_b`` (rad) are
        ``distance`` mm apart."""
        d = np.asarray(distance, dtype=float)
        return cls(
            theta_a=theta_a,
            theta_b=theta_b,
            distance=d,
            distance_sigma=np.ones(d.shape) if sigma is None else np.broadcast_to(np.asarray(sigma, float), d.shape),
            distance_labels=tuple(labels) if labels is not None else (),
        )

    def combined(self, other: "Measurements") -> "Measurements":
        """Both sets of rows (positions after positions, distances after distances)."""
        return Measurements(
            theta=np.concatenate([self.theta, other.theta]),
            points=np.concatenate([self.points, other.points]),
            sigma=np.concatenate([self.sigma, other.sigma]),
            theta_a=np.concatenate([self.theta_a, other.theta_a]),
            theta_b=np.concatenate([self.theta_b, other.theta_b]),
            distance=np.concatenate([self.distance, other.distance]),
            distance_sigma=np.concatenate([self.distance_sigma, other.distance_sigma]),
            position_labels=self.position_labels + other.position_labels,
            distance_labels=self.distance_labels + other.distance_labels,
        )

    def subset(self, positions: ArrayLike | None = None, distances: ArrayLike | None = None) -> "Measurements":
        """The rows selected by boolean masks or index arrays (None keeps all rows of a kind)."""
        p = np.arange(self.n_positions) if positions is None else np.arange(self.n_positions)[positions]
        d = np.arange(self.n_distances) if distances is None else np.arange(self.n_distances)[distances]
        return Measurements(
            theta=self.theta[p],
            points=self.points[p],
            sigma=self.sigma[p],
            theta_a=self.theta_a[d],
            theta_b=self.theta_b[d],
            distance=self.distance[d],
            distance_sigma=self.distance_sigma[d],
            position_labels=tuple(self.position_labels[k] for k in p),
            distance_labels=tuple(self.distance_labels[k] for k in d),
        )

    # ------------------------------------------------------------------ properties
    @property
    def n_positions(self) -> int:
        return int(self.theta.shape[0])

    @property
    def n_distances(self) -> int:
        return int(self.theta_a.shape[0])

    @property
    def n_equations(self) -> int:
        """Scalar equations: 3 per position row, 1 per distance row."""
        return 3 * self.n_positions + self.n_distances

    @property
    def all_theta(self) -> NDArray[np.float64]:
        """Every pose: position rows, then the A and then the B poses of the distance rows."""
        return np.concatenate([self.theta, self.theta_a, self.theta_b])

    def row_labels(self) -> list[str]:
        return list(self.position_labels) + list(self.distance_labels)

    # ------------------------------------------------------------------ checks
    def _check_values(self) -> None:
        bad_p = ~(np.isfinite(self.theta).all(-1) & np.isfinite(self.points).all(-1) & np.isfinite(self.sigma))
        bad_d = ~(
            np.isfinite(self.theta_a).all(-1)
            & np.isfinite(self.theta_b).all(-1)
            & np.isfinite(self.distance)
            & np.isfinite(self.distance_sigma)
        )
        _raise_rows(
            MeasurementError, "row(s) with a missing or non-finite value (NaN or inf)", bad_p, bad_d, self
        )
        _raise_rows(
            MeasurementError,
            "row(s) with sigma_mm <= 0 (sigma must be a positive standard deviation in mm)",
            ~(self.sigma > 0),
            ~(self.distance_sigma > 0),
            self,
        )
        _raise_rows(MeasurementError, "distance row(s) with distance_mm <= 0", np.zeros(self.n_positions, bool),
                    ~(self.distance > 0), self)


def _list_rows(labels: Sequence[str], mask: NDArray[np.bool_], detail=None) -> list[str]:
    rows = np.flatnonzero(mask)
    out = []
    for r in rows[:_MAX_LISTED]:
        out.append(labels[r] + (f": {detail(int(r))}" if detail else ""))
    return out


def _raise_rows(exc_type, what: str, bad_p, bad_d, meas: Measurements, detail_p=None, detail_d=None, hint=""):
    bad_p = np.asarray(bad_p, bool)
    bad_d = np.asarray(bad_d, bool)
    count = int(bad_p.sum() + bad_d.sum())
    if not count:
        return
    parts = _list_rows(meas.position_labels, bad_p, detail_p) + _list_rows(meas.distance_labels, bad_d, detail_d)
    total = meas.n_positions + meas.n_distances
    more = f" (first {_MAX_LISTED} of each kind listed)" if len(parts) < count else ""
    msg = f"{count} of {total} measurement {what}{more}:\n  " + "\n  ".join(parts[: 2 * _MAX_LISTED])
    if hint:
        msg += "\n" + hint
    idx = [(int(r),) for r in np.flatnonzero(bad_p)[:_MAX_LISTED]] + [
        (int(r) + meas.n_positions,) for r in np.flatnonzero(bad_d)[:_MAX_LISTED]
    ]
    if exc_type is UnreachableError:
        raise UnreachableError(msg, indices=idx, count=count)
    raise exc_type(msg)


def measurements_from_table(table: CsvTable) -> Measurements:
    """Measurements from a CSV table with the position or the distance columns (kind by header).

    Every row with an empty, non-numeric or non-finite cell is listed in one
    :class:`MeasurementError`, with its data row and line.
    """
    has_pos = table.has(*POSITION_COLUMNS)
    has_dist = table.has(*DISTANCE_COLUMNS)
    if has_pos == has_dist:
        what = "both" if has_pos else "neither"
        raise MeasurementError(
            f"{table.source}: the header has {what} of the position columns {POSITION_COLUMNS} and "
            f"the distance columns {DISTANCE_COLUMNS} (optional: sigma_mm); header: {table.columns}"
        )
    names = POSITION_COLUMNS if has_pos else DISTANCE_COLUMNS
    if table.has("sigma_mm"):
        names = names + ["sigma_mm"]
    idx = [table.columns.index(c) for c in names]
    values = np.full((len(table), len(names)), np.nan)
    bad_cells: dict[int, list[str]] = {}
    for r, row in enumerate(table.rows):
        for k, ci in enumerate(idx):
            cell = row[ci].strip()
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                bad_cells.setdefault(r, []).append(f"{names[k]}={cell!r}")
            values[r, k] = v
    if bad_cells:
        rows = sorted(bad_cells)
        parts = [f"{table.where(r)}: {', '.join(bad_cells[r])}" for r in rows[:_MAX_LISTED]]
        more = f" (first {_MAX_LISTED} listed)" if len(rows) > _MAX_LISTED else ""
        raise MeasurementError(
            f"{len(rows)} of {len(table)} row(s) with a missing, non-numeric or non-finite value{more}:\n  "
            + "\n  ".join(parts)
        )
    labels = [table.where(r) for r in range(len(table))]
    sigma = values[:, -1] if table.has("sigma_mm") else None
    if has_pos:
        return Measurements.from_positions(np.radians(values[:, 0:3]), values[:, 3:6], sigma, labels)
    return Measurements.from_distances(
        np.radians(values[:, 0:3]), np.radians(values[:, 3:6]), values[:, 6], sigma, labels
    )


def read_measurements(*paths: str | Path) -> Measurements:
    """Read one or more measurement CSV files (positions or distances, by header) into one
    :class:`Measurements`."""
    if not paths:
        raise MeasurementError("no measurement file given")
    out: Measurements | None = None
    for p in paths:
        m = measurements_from_table(read_csv(p))
        out = m if out is None else out.combined(m)
    return out  # type: ignore[return-value]


# =========================================================================== parameter names
def parameter_candidates(frame: bool = False) -> list[str]:
    """The 25 error parameter names, plus :data:`FRAME_NAMES` with ``frame``."""
    return list(_ERROR_NAMES) + (list(FRAME_NAMES) if frame else [])


def parameter_unit(name: str) -> str:
    """``'mm'`` or ``'rad'`` for a parameter name of :func:`parameter_candidates`."""
    if name in FRAME_NAMES:
        return FRAME_UNITS[FRAME_NAMES.index(name)]
    return _ERROR_UNITS[_ERROR_NAMES.index(name)]


def resolve_names(spec: str | Iterable[str] | None, *, frame: bool = False) -> list[str] | None:
    """Parameter names from a user's list: full names (``da_2``), source names for all chains
    (``da``), ``frame`` for the six frame parameters, ``all``; comma-separated text or a list.

    Returns None for None (the default: all identifiable parameters). Order follows
    :func:`parameter_candidates`.
    """
    if spec is None:
        return None
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec)]
    items = [s for s in items if s]
    if not items:
        raise ParameterError("empty list of parameters to fit")
    cand = parameter_candidates(frame=True)
    chosen: set[str] = set()
    for s in items:
        if s == "all":
            chosen.update(parameter_candidates(frame))
        elif s == "frame":
            chosen.update(FRAME_NAMES)
        elif s in cand:
            chosen.add(s)
        elif s in PER_CHAIN_SOURCES:
            chosen.update(f"{s}_{i}" for i in (1, 2, 3))
        else:
            raise ParameterError(
                f"unknown parameter {s!r}; valid: a source ({', '.join(PER_CHAIN_SOURCES)}, dd), "
                f"a per-chain name like da_2, {', '.join(FRAME_NAMES)}, 'frame' or 'all'"
            )
    if not frame and chosen & set(FRAME_NAMES):
        raise ParameterError(
            f"frame parameters {sorted(chosen & set(FRAME_NAMES))} requested without the instrument "
            "frame (use frame=True / --frame)"
        )
    return [n for n in cand if n in chosen]


# =========================================================================== instrument frame
def _rot3(axis: int, angle: float) -> NDArray[np.float64]:
    """3x3 rotation about axis 0/1/2 (x/y/z), the upper block of :func:`kinematics.rot`."""
    return rot("xyz"[axis], angle)[:3, :3]


def _drot3(axis: int, angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    i, j = {0: (1, 2), 1: (2, 0), 2: (0, 1)}[axis]
    D = np.zeros((3, 3))
    D[i, i] = D[j, j] = -s
    D[i, j], D[j, i] = -c, c
    return D


@dataclass(frozen=True)
class InstrumentFrame:
    """Rigid transform from the robot frame to the instrument frame: ``m = rotation @ p +
    translation_mm``.

    Internally ``rotation = R0 Rx(rx) Rz(rz) Ry(ry)`` and ``translation = R0 Rx Rz t`` with
    ``params = (t_x, t_y, t_z, rx, ry, rz)`` (mm, rad) and a fixed ``R0``.
    """

    params: NDArray[np.float64]
    R0: NDArray[np.float64]

    @classmethod
    def identity(cls) -> "InstrumentFrame":
        return cls(np.zeros(6), np.eye(3))

    @property
    def _parts(self):
        t = self.params[:3]
        rx, ry, rz = self.params[3:]
        Rx, Ry, Rz = _rot3(0, rx), _rot3(1, ry), _rot3(2, rz)
        return t, Rx, Ry, Rz

    @property
    def rotation(self) -> NDArray[np.float64]:
        """(3, 3) rotation, robot frame to instrument frame."""
        _, Rx, Ry, Rz = self._parts
        return self.R0 @ Rx @ Rz @ Ry

    @property
    def translation_mm(self) -> NDArray[np.float64]:
        """(3,) mm: where the robot's origin is in the instrument frame."""
        t, Rx, _, Rz = self._parts
        return self.R0 @ Rx @ Rz @ t

    def apply(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Robot-frame points ``(..., 3)`` mm to the instrument frame."""
        return p @ self.rotation.T + self.translation_mm

    def inverse_apply(self, m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Instrument-frame points ``(..., 3)`` mm to the robot frame."""
        return (m - self.translation_mm) @ self.rotation

    def jacobian(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """``d apply(p) / d params``, shape ``(..., 3, 6)``."""
        t, Rx, Ry, Rz = self._parts
        rx, ry, rz = self.params[3:]
        A = self.R0 @ Rx @ Rz
        q = p @ Ry.T + t
        w = q @ Rz.T
        dT = np.broadcast_to(A, p.shape[:-1] + (3, 3))
        d_ry = (p @ _drot3(1, ry).T) @ A.T
        d_rz = (q @ _drot3(2, rz).T) @ (self.R0 @ Rx).T
        d_rx = (w @ _drot3(0, rx).T) @ self.R0.T
        return np.concatenate([dT, d_rx[..., None], d_ry[..., None], d_rz[..., None]], axis=-1)

    def to_dict(self) -> dict[str, Any]:
        from scipy.spatial.transform import Rotation

        R = self.rotation
        return {
            "rotation_matrix": R.tolist(),
            "rotation_vector_deg": np.degrees(Rotation.from_matrix(R).as_rotvec()).tolist(),
            "translation_mm": self.translation_mm.tolist(),
            "convention": "instrument = rotation @ robot + translation_mm",
        }


def _kabsch(p: NDArray[np.float64], m: NDArray[np.float64]) -> InstrumentFrame:
    """The rigid transform that best maps robot points ``p`` onto measured ``m`` (least squares)."""
    pc, mc = p.mean(0), m.mean(0)
    H = (p - pc).T @ (m - mc)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    c = mc - R @ pc
    return InstrumentFrame(np.concatenate([R.T @ c, np.zeros(3)]), R)


# =========================================================================== the model
@dataclass
class _Model:
    """Prediction of the measurements and their Jacobian for a full parameter vector."""

    robot: DeltaRobot
    meas: Measurements
    frame_R0: NDArray[np.float64] | None  # None: no instrument frame

    def __post_init__(self) -> None:
        self.theta_all = self.meas.all_theta
        self.n_pos = self.meas.n_positions
        self.n_dist = self.meas.n_distances
        self.w_pos = 1.0 / self.meas.sigma
        self.w_dist = 1.0 / self.meas.distance_sigma
        self.n_full = 25 + (6 if self.frame_R0 is not None else 0)

    def robot_with(self, full: NDArray[np.float64]) -> DeltaRobot:
        return self.robot.with_errors(ErrorParams.from_vector(full[:25]))

    def frame(self, full: NDArray[np.float64]) -> InstrumentFrame | None:
        if self.frame_R0 is None:
            return None
        return InstrumentFrame(np.array(full[25:31]), self.frame_R0)

    def tool(self, full: NDArray[np.float64]):
        """Tool positions and ``dT/de`` at every pose of the measurements."""
        chains = self.robot_with(full).chains()
        fw = solve_forward(self.theta_all, chains)
        if not fw.reachable.all():
            bad = np.flatnonzero(~fw.reachable)
            raise ConvergenceError(
                f"the fit left the robot's assembly mode: {len(bad)} measured pose(s) have no forward "
                f"solution with the current parameters (first pose indices {bad[:5].tolist()}); "
                "check the start robot and the measurements, or add bounds"
            )
        J = parameter_jacobian(fw.points, self.theta_all, chains, check=False)
        return fw.points, J

    def predict(self, full: NDArray[np.float64], *, jac: bool = False):
        """Predicted measurement values (positions ``(n, 3)``, distances ``(m,)``) and, with
        ``jac``, their Jacobians ``(n, 3, n_full)`` and ``(m, n_full)``."""
        T, J = self.tool(full)
        n, m = self.n_pos, self.n_dist
        Tp, Jp = T[:n], J[:n]
        fr = self.frame(full)
        if fr is not None:
            pred_p = fr.apply(Tp)
        else:
            pred_p = Tp
        TA, TB = T[n : n + m], T[n + m :]
        diff = TA - TB
        dist = np.linalg.norm(diff, axis=-1)
        if not jac:
            return pred_p, dist
        Jpos = np.zeros((n, 3, self.n_full))
        if fr is not None:
            Jpos[:, :, :25] = np.einsum("ij,njk->nik", fr.rotation, Jp)
            Jpos[:, :, 25:] = fr.jacobian(Tp)
        else:
            Jpos[:, :, :25] = Jp
        Jdist = np.zeros((m, self.n_full))
        with np.errstate(invalid="ignore", divide="ignore"):
            u = diff / dist[:, None]
        Jdist[:, :25] = np.einsum("nk,nkp->np", u, J[n : n + m] - J[n + m :])
        return pred_p, dist, Jpos, Jdist

    def residuals(self, full: NDArray[np.float64]) -> NDArray[np.float64]:
        """Weighted residuals (prediction - measurement) / sigma: 3 per position row, then 1 per
        distance row."""
        pred_p, dist = self.predict(full)
        rp = (pred_p - self.meas.points) * self.w_pos[:, None]
        rd = (dist - self.meas.distance) * self.w_dist
        return np.concatenate([rp.ravel(), rd])

    def jacobian(self, full: NDArray[np.float64]) -> NDArray[np.float64]:
        """Weighted Jacobian ``(n_equations, n_full)``."""
        _, _, Jpos, Jdist = self.predict(full, jac=True)
        Jpos = Jpos * self.w_pos[:, None, None]
        Jdist = Jdist * self.w_dist[:, None]
        return np.concatenate([Jpos.reshape(-1, self.n_full), Jdist])

    def position_effect(self, full: NDArray[np.float64]) -> NDArray[np.float64]:
        """RMS over all measured poses of ``|dT/de_k|`` (mm per unit), one per full parameter."""
        T, J = self.tool(full)
        s = np.sqrt(np.mean(np.sum(J * J, axis=-2), axis=0))
        if self.frame_R0 is None:
            return s
        fr = self.frame(full)
        Jf = fr.jacobian(T)
        return np.concatenate([s, np.sqrt(np.mean(np.sum(Jf * Jf, axis=-2), axis=0))])

    def full_names(self) -> list[str]:
        return parameter_candidates(self.frame_R0 is not None)


# =========================================================================== identifiability
@dataclass(frozen=True)
class Dependency:
    """One direction of the parameters that the measurements cannot see.

    Attributes
    ----------
    fixed : str
        The parameter held at its start value because of this direction.
    coefficients : dict of str to float
        The unidentifiable direction (``fixed`` has coefficient 1): moving the parameters by
        ``t * coefficients`` changes no measured value (to first order; exactly for structural
        dependencies such as ``r1`` / ``r2``).
    direction : str
        The same as text, e.g. ``'dr2_1 + dr1_1'``.
    acts_as : str
        What the fixed parameter's effect equals, e.g. ``'dr2_1 acts as -dr1_1'``, ``'Re_2 acts
        as da_2'``, or ``'dd has no effect on these measurements'``.
    """

    fixed: str
    coefficients: dict[str, float]
    direction: str
    acts_as: str


@dataclass(frozen=True)
class Identifiability:
    """What a set of measurements can identify (see :func:`identifiability`).

    Attributes
    ----------
    names : list of str
        The candidate parameters examined.
    singular_values : ndarray
        Of the column-scaled identification Jacobian over ``names`` (descending).
    rank : int
        Numerical rank (singular values above ``rtol * max``).
    rtol : float
    condition_number : float
        Of the scaled Jacobian over the ``base`` parameters (finite by construction).
    base : list of str
        An identifiable parameter set of size ``rank`` (the parameters to fit).
    dependencies : list of Dependency
        One per parameter of ``names`` not in ``base``, with the direction that made it so.
    estimates : dict of str to str
        For each base parameter whose estimate absorbs fixed ones, what it estimates, e.g.
        ``{'dr1_1': 'dr1_1 - dr2_1', 'da_2': 'da_2 + Re_2'}``.
    scale : ndarray
        Position effect (mm per unit) used to scale each column of ``names``.
    null_space : ndarray, (len(names), len(dependencies))
        Unscaled null directions, column j has 1 at ``dependencies[j].fixed`` and 0 at the other
        fixed parameters.
    """

    names: list[str]
    singular_values: NDArray[np.float64]
    rank: int
    rtol: float
    condition_number: float
    base: list[str]
    dependencies: list[Dependency]
    estimates: dict[str, str]
    scale: NDArray[np.float64]
    null_space: NDArray[np.float64]

    @property
    def fixed(self) -> list[str]:
        return [d.fixed for d in self.dependencies]

    @property
    def full_rank(self) -> bool:
        return self.rank == len(self.names)

    def describe(self) -> str:
        """Several lines of text: rank, condition number, every dependency."""
        lines = [
            f"rank {self.rank} of {len(self.names)} candidate parameters, condition number of the "
            f"base set {self.condition_number:.4g}"
        ]
        for d in self.dependencies:
            lines.append(f"  not identifiable: {d.direction}  ({d.acts_as}; {d.fixed} fixed)")
        for k, v in self.estimates.items():
            lines.append(f"  {k} estimates {v}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return _json_safe({
            "candidates": list(self.names),
            "rank": self.rank,
            "rank_rtol": self.rtol,
            "condition_number": self.condition_number,
            "singular_values": self.singular_values.tolist(),
            "base_parameters": list(self.base),
            "unidentifiable": [
                {"fixed": d.fixed, "direction": d.direction, "acts_as": d.acts_as,
                 "coefficients": d.coefficients}
                for d in self.dependencies
            ],
            "base_estimates": dict(self.estimates),
        })


def _fmt_coef(c: float) -> str:
    r = round(c)
    if abs(c - r) < 1e-6 * max(1.0, abs(c)):
        return "" if abs(r) == 1 else f"{abs(int(r))} "
    return f"{abs(c):.4g} "


def _combo(terms: Sequence[tuple[float, str]]) -> str:
    out = ""
    for k, (c, name) in enumerate(terms):
        sign = "-" if c < 0 else "+"
        mag = _fmt_coef(c)
        if k == 0:
            out = ("-" if c < 0 else "") + mag + name
        else:
            out += f" {sign} {mag}{name}"
    return out


def _analyse(Jw: NDArray[np.float64], scale: NDArray[np.float64], names: list[str], rtol: float,
             what: str) -> Identifiability:
    """Identifiability from the weighted Jacobian over ``names`` and their position effects."""
    p = len(names)
    safe = np.where(scale > 0, scale, 1.0)
    Js = Jw / safe
    if Js.shape[0] == 0:
        sv, Vt = np.zeros(0), np.eye(p)
    else:
        _, sv, Vt = np.linalg.svd(Js, full_matrices=Js.shape[0] < p)
    smax = sv[0] if sv.size and sv[0] > 0 else 1.0
    rank = int(np.sum(sv > rtol * smax))
    sv_full = np.concatenate([sv, np.zeros(p - sv.size)]) if sv.size < p else sv[:p]
    N = Vt[rank:].T  # scaled null basis (p, k), orthonormal
    k = N.shape[1]
    order = [n for n in _FIX_PREFERENCE if n in names] + [n for n in names if n not in _FIX_PREFERENCE]
    fixed_idx: list[int] = []
    for name in order:
        if len(fixed_idx) == k:
            break
        trial = fixed_idx + [names.index(name)]
        if np.linalg.svd(N[trial], compute_uv=False)[-1] > 1e-6:
            fixed_idx = trial
    base_idx = [i for i in range(p) if i not in fixed_idx]
    deps: list[Dependency] = []
    estimates: dict[str, list[tuple[float, str]]] = {}
    Nu = np.zeros((p, k))
    if k:
        Nn = N @ np.linalg.inv(N[fixed_idx])  # scaled, 1 at its fixed parameter
        Nn[np.abs(Nn) < 1e-7] = 0.0
        Nu = Nn / safe[:, None] * safe[fixed_idx][None, :]  # unscaled: unit of fixed per unit
        for j, fi in enumerate(fixed_idx):
            coefs = {names[i]: float(Nu[i, j]) for i in [fi] + base_idx if Nn[i, j] != 0.0}
            fname = names[fi]
            others = [(c, n) for n, c in coefs.items() if n != fname]
            terms = sorted([(1.0, fname)] + others, key=lambda t: names.index(t[1]))
            if terms[0][0] < 0:
                terms = [(-c, n) for c, n in terms]
            direction = _combo(terms)
            if not others:
                acts = f"{fname} has no effect on {what}"
            else:
                acts = f"{fname} acts as " + _combo([(-c, n) for c, n in others])
            deps.append(Dependency(fname, coefs, direction, acts))
            for c, n in others:
                estimates.setdefault(n, [(1.0, n)]).append((-c, fname))
    if base_idx and Js.shape[0]:
        sb = np.linalg.svd(Js[:, base_idx], compute_uv=False)
        cond = float(sb[0] / sb[-1]) if sb[-1] > 0 else math.inf
    else:
        cond = math.inf
    return Identifiability(
        names=list(names),
        singular_values=sv_full,
        rank=rank,
        rtol=rtol,
        condition_number=cond,
        base=[names[i] for i in base_idx],
        dependencies=deps,
        estimates={n: _combo(t) for n, t in estimates.items()},
        scale=scale,
        null_space=Nu,
    )


def _what(meas: Measurements) -> str:
    if meas.n_positions and meas.n_distances:
        return "the measured positions and distances"
    return "the measured positions" if meas.n_positions else "the measured distances"


def identifiability(
    robot: DeltaRobot,
    measurements: Measurements,
    names: str | Iterable[str] | None = None,
    *,
    frame: bool = False,
    rtol: float = 1e-8,
) -> Identifiability:
    """What ``measurements`` can identify of ``robot``'s error parameters.

    The identification Jacobian (weighted residuals by parameters) is evaluated at the
    measurements' poses on ``robot`` (its errors are the linearisation point), its columns are
    scaled by their position effect (module docstring), and its SVD gives the numerical rank
    (singular values above ``rtol`` times the largest) and the null space. A base set is chosen
    by fixing, for each null direction, the first parameter in a fixed preference order (clearance
    terms, then ``dr2``, ``dd``, ``dalpha_1``, ...) whose removal restores full rank; the null
    directions are rewritten so that each has coefficient 1 at its fixed parameter.

    Parameters
    ----------
    names : str or list of str, optional
        Candidate parameters (see :func:`resolve_names`); default all (with the frame's six).
    frame : bool
        Include an instrument frame (needs position rows).
    rtol : float
        Relative singular value below which a direction counts as unidentifiable.
    """
    model = _make_model(robot, measurements, frame)
    full = _start_vector(robot, model, measurements)
    cand = resolve_names(names, frame=frame) or parameter_candidates(frame)
    idx = [model.full_names().index(n) for n in cand]
    Jw = model.jacobian(full)[:, idx]
    scale = model.position_effect(full)[idx]
    return _analyse(Jw, scale, cand, rtol, _what(measurements))


# =========================================================================== validation
def _make_model(robot: DeltaRobot, meas: Measurements, frame: bool) -> _Model:
    if frame and meas.n_positions < 3:
        raise MeasurementError(
            f"an instrument frame needs at least 3 position rows (got {meas.n_positions}); "
            "distances alone cannot locate a frame"
        )
    return _Model(robot, meas, np.eye(3) if frame else None)


def _start_vector(robot: DeltaRobot, model: _Model, meas: Measurements) -> NDArray[np.float64]:
    full = robot.errors.as_vector()
    if model.frame_R0 is None:
        return full
    T = robot.forward(meas.theta, unreachable="nan")
    ok = np.isfinite(T).all(-1)
    fr = _kabsch(T[ok], meas.points[ok])
    model.frame_R0 = fr.R0
    return np.concatenate([full, fr.params])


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


# =========================================================================== results
def _json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (JSON has no NaN) and numpy scalars
    and arrays turned into Python numbers and lists."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj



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
        Every candidate parameter (25, plus 6 with the frame).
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


# =========================================================================== calibrate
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
    from scipy.optimize import least_squares
    from scipy.stats import chi2

    if loss not in LOSSES:
        raise ParameterError(f"loss: expected one of {', '.join(LOSSES)}, got {loss!r}")
    if measurements.n_equations == 0:
        raise MeasurementError("no measurement rows")
    _validate(robot, measurements, frame, max_deviation_mm)
    model = _make_model(robot, measurements, frame)
    full0 = _start_vector(robot, model, measurements)
    all_names = model.full_names()
    explicit = resolve_names(fit, frame=frame)
    cand = explicit or all_names
    cidx = [all_names.index(n) for n in cand]
    if explicit is not None and len(explicit) >= measurements.n_equations:
        raise MeasurementError(_need_message(len(explicit), measurements))
    if explicit is None and measurements.n_equations <= len(cand):
        # the data may limit the rank: say what the parameters need, from generic poses
        p_struct = _structural_rank(robot, measurements, frame, cand, rtol)
        if measurements.n_equations <= p_struct:
            raise MeasurementError(_need_message(p_struct, measurements))
    Jw0 = model.jacobian(full0)
    idf0 = _analyse(Jw0[:, cidx], model.position_effect(full0)[cidx], cand, rtol, _what(measurements))
    if explicit is not None and not idf0.full_rank:
        deps = "; ".join(f"{d.direction} ({d.acts_as})" for d in idf0.dependencies)
        raise ParameterError(
            f"the chosen parameters cannot all be identified from {_what(measurements)} (rank "
            f"{idf0.rank} of {len(cand)}): unidentifiable combination(s): {deps}. Drop "
            f"{', '.join(idf0.fixed)} from the list, or leave the choice to the automatic base set"
        )
    fitted = idf0.base
    if not fitted:
        raise ParameterError(f"no parameter can be identified from {_what(measurements)}")
    if len(fitted) >= measurements.n_equations:
        raise MeasurementError(_need_message(len(fitted), measurements))
    fidx = np.array([all_names.index(n) for n in fitted])
    lo, hi = _parse_bounds(bounds, fitted)

    def expand(x: NDArray) -> NDArray:
        full = full0.copy()
        full[fidx] = x
        return full

    rows_p = np.ones(measurements.n_positions, bool)
    rows_d = np.ones(measurements.n_distances, bool)

    def eq_mask() -> NDArray[np.bool_]:
        return np.concatenate([np.repeat(rows_p, 3), rows_d])

    def fun(x):
        try:
            return model.residuals(expand(x))[mask]
        except ConvergenceError:  # a trial step left the assembly mode: trf shrinks its region
            return np.full(int(mask.sum()), np.nan)

    def jac(x):
        return model.jacobian(expand(x))[mask][:, fidx]

    x0 = np.clip(full0[fidx], lo, hi)
    x = x0
    nfev = 0
    mask = eq_mask()
    r_before = model.residuals(expand(x0))
    used_scale = math.nan
    messages = []
    converged = True

    def run(x, loss_name, scale):
        nonlocal nfev
        sol = least_squares(fun, x, jac=jac, bounds=(lo, hi), method="trf", loss=loss_name,
                            f_scale=scale, x_scale="jac", max_nfev=max_nfev,
                            xtol=1e-12, ftol=1e-12, gtol=1e-12)
        nfev += sol.nfev
        return sol

    if loss == "linear":
        sol = run(x, "linear", 1.0)
        x = sol.x
        converged = sol.status > 0
        messages.append(sol.message)
    else:
        s = _robust_scale(r_before) if f_scale is None else f_scale
        for _ in range(8):
            scale = max(2.5 * s if f_scale is None else f_scale, 1e-12)
            sol = run(x, loss, scale)
            x = sol.x
            used_scale = scale
            converged = converged and sol.status > 0
            messages.append(sol.message)
            if f_scale is not None:
                break
            s_new = _robust_scale(model.residuals(expand(x)))
            if abs(s_new - s) <= 0.05 * s:
                break
            s = s_new
    r_all = _studentized(model, expand(x), fidx, model.residuals(expand(x)), rtol)
    # noise level: MAD first, then the RMS of the rows that are not grossly off (efficient)
    sp, sd = _row_scores(r_all, measurements.n_positions, _robust_scale(r_all))
    gross = np.concatenate([np.repeat(sp > chi2.ppf(1 - 1e-9, 3), 3), sd > chi2.ppf(1 - 1e-9, 1)])
    s_rob = float(np.sqrt(np.mean(r_all[~gross] ** 2))) if (~gross).any() else 0.0
    sp, sd = _row_scores(r_all, measurements.n_positions, s_rob)
    out_p = sp > chi2.ppf(1.0 - outlier_probability, 3)
    out_d = sd > chi2.ppf(1.0 - outlier_probability, 1)
    if loss != "linear" and refit_inliers and (out_p.any() or out_d.any()):
        rows_p, rows_d = ~out_p, ~out_d
        mask = eq_mask()
        if len(fitted) >= int(mask.sum()):
            raise MeasurementError(
                f"after removing {int(out_p.sum() + out_d.sum())} outlier row(s) too few rows remain: "
                + _need_message(len(fitted), measurements.subset(rows_p, rows_d))
            )
        sol = run(x, "linear", 1.0)
        x = sol.x
        converged = converged and sol.status > 0
        messages.append(sol.message)
    full = expand(x)
    # ---- statistics on the rows used in the final pass
    r_used = model.residuals(full)[mask]
    J_all = model.jacobian(full)
    J_used = J_all[mask][:, fidx]
    dof = int(mask.sum()) - len(fitted)
    s2 = float(r_used @ r_used / dof) if dof > 0 else math.nan
    scale = model.position_effect(full)[fidx]
    scale = np.where(scale > 0, scale, 1.0)
    U, sv, Vt = np.linalg.svd(J_used / scale, full_matrices=False)
    inv_sv2 = np.where(sv > rtol * sv[0], 1.0 / sv**2, np.inf)
    cov = (Vt.T * inv_sv2) @ Vt / np.outer(scale, scale) * s2
    se = np.sqrt(np.abs(np.diag(cov)))
    idf = _analyse(J_all[mask][:, cidx], model.position_effect(full)[cidx], cand, rtol, _what(measurements))
    # ---- assemble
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
    n_pos = measurements.n_positions

    def unweighted(r):
        rp = r[: 3 * n_pos].reshape(n_pos, 3) * measurements.sigma[:, None]
        rd = r[3 * n_pos :] * measurements.distance_sigma
        return rp, rd

    bp, bd = unweighted(r_before)
    ap, ad = unweighted(model.residuals(full))
    outliers = [
        Outlier(measurements.position_labels[i], "position", int(i), float(np.linalg.norm(ap[i])), float(sp[i]))
        for i in np.flatnonzero(out_p)
    ] + [
        Outlier(measurements.distance_labels[i], "distance", int(i), float(abs(ad[i])), float(sd[i]))
        for i in np.flatnonzero(out_d)
    ]
    return CalibrationResult(
        robot=model.robot_with(full),
        start=robot,
        frame=model.frame(full),
        parameters=params,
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
        outliers=outliers,
        loss=loss,
        f_scale=used_scale,
        converged=bool(converged),
        message="; ".join(dict.fromkeys(messages)),
        nfev=nfev,
    )


# =========================================================================== workspace, poses
@dataclass(frozen=True)
class Workspace:
    """A vertical cylinder of tool positions (mm): ``x^2 + z^2 <= radius^2``, ``y_min <= y <= y_max``.

    :meth:`default` gives radius ``a / 2`` and ``y`` from ``-(c + d)`` down to
    ``-(c + 0.8 a + d)`` (for the paper's robot: radius 100 mm, y from -400 to -560 mm).
    """

    radius_mm: float
    y_min_mm: float
    y_max_mm: float

    def __post_init__(self) -> None:
        if not (self.radius_mm >= 0 and self.y_min_mm < self.y_max_mm):
            raise ParameterError(
                f"workspace: need radius_mm >= 0 and y_min_mm < y_max_mm, got {self.radius_mm}, "
                f"{self.y_min_mm}, {self.y_max_mm}"
            )

    @classmethod
    def default(cls, robot: DeltaRobot) -> "Workspace":
        return cls(0.5 * robot.a, -(robot.c + 0.8 * robot.a + robot.d), -(robot.c + robot.d))

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether each of ``points (..., 3)`` mm lies in the cylinder, shape ``(...)``."""
        p = as_batch3(points, "points")
        return (np.hypot(p[..., 0], p[..., 2]) <= self.radius_mm) & (p[..., 1] >= self.y_min_mm) & (
            p[..., 1] <= self.y_max_mm)

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        """``n`` points uniform in the cylinder, ``(n, 3)`` mm."""
        r = self.radius_mm * np.sqrt(rng.uniform(0.0, 1.0, n))
        phi = rng.uniform(0.0, 2.0 * np.pi, n)
        y = rng.uniform(self.y_min_mm, self.y_max_mm, n)
        return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=-1)


def random_poses(
    robot: DeltaRobot, n: int, rng: np.random.Generator | int | None = None,
    workspace: Workspace | None = None, *, max_cond: float = 20.0,
) -> NDArray[np.float64]:
    """``n`` random commanded poses ``theta (n, 3)`` rad: the nominal inverse of uniform points of
    ``workspace`` (default :meth:`Workspace.default`), keeping poses whose kinematic condition
    number (``dT/dtheta``) is below ``max_cond``."""
    rng = np.random.default_rng(rng)
    ws = workspace or Workspace.default(robot)
    nominal = robot.nominal()
    out: list[NDArray] = []
    have = 0
    for _ in range(50):
        th, ok = _good_poses(nominal, ws.sample(rng, max(2 * (n - have), 16)), max_cond)
        out.append(th[ok])
        have += int(ok.sum())
        if have >= n:
            break
    theta = np.concatenate(out)[:n]
    if len(theta) < n:
        raise ParameterError(f"the workspace {ws} holds too few well-conditioned reachable poses")
    return theta


def _good_poses(nominal: DeltaRobot, pts: NDArray[np.float64], max_cond: float):
    """Nominal inverse of ``pts (m, 3)`` mm and whether each pose is reachable with a kinematic
    condition number below ``max_cond``: ``theta (m, 3)`` rad (NaN where not), ``ok (m,)``."""
    res = solve_inverse(pts, nominal.chains())
    ok = res.reachable.copy()
    if ok.any():
        c = conditioning(pts[ok], res.theta[ok], nominal.chains())
        amp = amplification(pts[ok], res.theta[ok], nominal.chains()).length
        # never plan a near-singular pose (issue 16), whatever max_cond allows
        ok[np.flatnonzero(ok)[~((c.cond < max_cond) & (amp <= DEFAULT_MAX_AMPLIFICATION))]] = False
    return res.theta, ok


def random_pairs(
    robot: DeltaRobot, n: int, rng: np.random.Generator | int | None = None,
    workspace: Workspace | None = None, *, length_mm: float | None = None, max_cond: float = 20.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``n`` random pairs of commanded poses, ``theta_a, theta_b (n, 3)`` rad, both ends inside
    ``workspace`` and well conditioned (as :func:`random_poses`). Without ``length_mm`` the two
    ends are independent; with it the nominal tool positions are exactly ``length_mm`` apart in a
    random direction (a ball bar of that length)."""
    rng = np.random.default_rng(rng)
    ws = workspace or Workspace.default(robot)
    if length_mm is None:
        th = random_poses(robot, 2 * n, rng, ws, max_cond=max_cond)
        return th[:n], th[n:]
    L = float(length_mm)
    if not (math.isfinite(L) and L > 0):
        raise ParameterError(f"bar length: expected a positive number of mm, got {length_mm}")
    nominal = robot.nominal()
    out_a: list[NDArray] = []
    out_b: list[NDArray] = []
    have = 0
    for _ in range(50):
        m = max(4 * (n - have), 64)
        A = ws.sample(rng, m)
        u = rng.normal(size=(m, 3))
        B = A + L * u / np.linalg.norm(u, axis=-1, keepdims=True)
        inside = ws.contains(B)
        ta, oka = _good_poses(nominal, A[inside], max_cond)
        tb, okb = _good_poses(nominal, B[inside], max_cond)
        ok = oka & okb
        out_a.append(ta[ok])
        out_b.append(tb[ok])
        have += int(ok.sum())
        if have >= n:
            break
    if have < n:
        raise ParameterError(
            f"too few well-conditioned pose pairs {L:g} mm apart fit in the workspace {ws} "
            f"(found {have} of {n}); use a shorter bar or a larger workspace")
    return np.concatenate(out_a)[:n], np.concatenate(out_b)[:n]


@dataclass(frozen=True)
class _PlanStats:
    """What a measurement plan achieves (the common part of :class:`PosePlan` and
    :class:`PairPlan`).

    Attributes
    ----------
    criterion : str
        ``'D'`` (log-determinant) or ``'E'`` (smallest singular value).
    fitted : list of str
        The base parameters the plan is for.
    identifiability : Identifiability
        Of the planned measurements (its condition number is what :func:`calibrate` will report).
    sigma_min, logdet : float
        Smallest singular value and log-determinant of the information matrix ``J^T J`` of the
        planned measurements, ``J`` scaled by the parameters' RMS position effect over the
        candidates.
    predicted_rms_mm : float
        Expected RMS error of the calibrated model's prediction of the measured quantity (the 3-D
        tool position for poses, the distance for pairs) over all candidates, with ``noise_mm``
        per measured coordinate: ``noise * sqrt(mean trace(J_c (J^T J)^-1 J_c^T))``.
    random_cond, random_sigma_min, random_logdet, random_predicted_rms_mm : ndarray
        The same for ``n_random`` sets of as many random candidates.
    n_candidates : int
    noise_mm : float
    """

    criterion: str
    fitted: list[str]
    identifiability: Identifiability
    sigma_min: float
    logdet: float
    predicted_rms_mm: float
    random_cond: NDArray[np.float64]
    random_sigma_min: NDArray[np.float64]
    random_logdet: NDArray[np.float64]
    random_predicted_rms_mm: NDArray[np.float64]
    n_candidates: int
    noise_mm: float

    _what = "poses"
    _quantity = "RMS error"

    @property
    def cond(self) -> float:
        return self.identifiability.condition_number

    @property
    def n_planned(self) -> int:
        raise NotImplementedError

    def summary(self) -> str:
        med = lambda v: float(np.median(v))  # noqa: E731
        return (
            f"{self.n_planned} {self._what} ({self.criterion}-optimal over {self.n_candidates} candidates) "
            f"for {len(self.fitted)} base parameters:\n"
            f"  planned: condition number {self.cond:.4g}, sigma_min {self.sigma_min:.4g}, "
            f"log det {self.logdet:.4g}, predicted {self._quantity} {self.predicted_rms_mm:.3g} mm "
            f"at {self.noise_mm:g} mm noise\n"
            f"  random (median of {len(self.random_cond)} sets): condition number "
            f"{med(self.random_cond):.4g}, sigma_min {med(self.random_sigma_min):.4g}, log det "
            f"{med(self.random_logdet):.4g}, predicted {self._quantity} "
            f"{med(self.random_predicted_rms_mm):.3g} mm"
        )

    def _stats_dict(self) -> dict[str, Any]:
        def stats(v):
            return {"median": float(np.median(v)), "min": float(np.min(v)), "max": float(np.max(v))}

        return {
            "criterion": self.criterion,
            "n_candidates": self.n_candidates,
            "fitted": list(self.fitted),
            "noise_mm": self.noise_mm,
            "planned": {"condition_number": self.cond, "sigma_min": self.sigma_min, "logdet": self.logdet,
                        "predicted_rms_mm": self.predicted_rms_mm},
            "random": {"n_sets": len(self.random_cond), "condition_number": stats(self.random_cond),
                       "sigma_min": stats(self.random_sigma_min), "logdet": stats(self.random_logdet),
                       "predicted_rms_mm": stats(self.random_predicted_rms_mm)},
            "identifiability": self.identifiability.to_dict(),
        }


@dataclass(frozen=True)
class PosePlan(_PlanStats):
    """Result of :func:`plan_poses`: the fields of the plan's statistics (criterion, fitted,
    identifiability, sigma_min, logdet, predicted_rms_mm, random_*, n_candidates, noise_mm:
    see ``_PlanStats``) and

    Attributes
    ----------
    theta : ndarray, (n, 3), rad
        Planned commanded poses.
    points : ndarray, (n, 3), mm
        Where the nominal robot puts the tool there.
    """

    theta: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    points: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def n_planned(self) -> int:
        return len(self.theta)

    def to_dict(self) -> dict[str, Any]:
        return _json_safe({"n_poses": len(self.theta), **self._stats_dict()})


@dataclass(frozen=True)
class PairPlan(_PlanStats):
    """Result of :func:`plan_pairs`: pairs of poses for distance measurements (a ball bar or an
    artefact), with the statistics of :class:`PosePlan` and

    Attributes
    ----------
    theta_a, theta_b : ndarray, (n, 3), rad
        The two commanded poses of each pair.
    points_a, points_b : ndarray, (n, 3), mm
        Where the nominal robot puts the tool there.
    length_mm : float or None
        The bar length the pairs were planned for (their nominal distance), or None (any).
    """

    theta_a: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    theta_b: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    points_a: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    points_b: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    length_mm: float | None = None

    _what = "pose pairs"
    _quantity = "RMS distance error"

    @property
    def n_planned(self) -> int:
        return len(self.theta_a)

    @property
    def distance_mm(self) -> NDArray[np.float64]:
        """Nominal distance of each pair, ``(n,)`` mm."""
        return np.linalg.norm(self.points_a - self.points_b, axis=-1)

    def to_dict(self) -> dict[str, Any]:
        return _json_safe({"n_pairs": len(self.theta_a), "length_mm": self.length_mm, **self._stats_dict()})


def _info_stats(Jc: NDArray, sel: NDArray, noise: float) -> tuple[float, float, float]:
    """sigma_min, logdet of J^T J over the selected candidates, predicted RMS over all."""
    J = Jc[sel].reshape(-1, Jc.shape[-1])
    M = J.T @ J
    w = np.linalg.eigvalsh(M)
    if w[0] <= 0:
        return 0.0, -math.inf, math.inf
    Minv = np.linalg.inv(M)
    tr = np.sum((Jc @ Minv) * Jc, axis=(-2, -1))
    return float(math.sqrt(w[0])), float(np.sum(np.log(w))), float(noise * math.sqrt(np.mean(tr)))


def plan_poses(
    robot: DeltaRobot,
    n: int = 30,
    *,
    fit: str | Iterable[str] | None = None,
    frame: bool = False,
    criterion: str = "D",
    workspace: Workspace | None = None,
    n_candidates: int = 2000,
    n_random: int = 50,
    noise_mm: float = 0.01,
    seed: int | None = 0,
    max_cond: float = 20.0,
    exchange_passes: int = 3,
) -> PosePlan:
    """Choose ``n`` well-conditioned measurement poses (position measurements) inside ``workspace``.

    Candidates are ``n_candidates`` random poses (:func:`random_poses`); the base parameter set is
    found on all of them (:func:`identifiability`, or the explicit ``fit``); the design maximises
    ``log det(J^T J)`` (``criterion='D'``) or the smallest singular value of ``J`` (``'E'``) by
    greedy selection followed by ``exchange_passes`` passes of a Fedorov exchange (each selected
    pose swapped for the best candidate). Poses are planned at ``robot``'s errors (normally the
    nominal robot); with ``frame`` the six instrument-frame parameters (at the identity) are
    part of the design. The E criterion screens each exchange by the log-det gain and evaluates
    the smallest eigenvalue for the 200 best candidates.

    The result compares the plan with ``n_random`` sets of ``n`` random candidates.
    """
    if criterion not in ("D", "E"):
        raise ParameterError(f"criterion: expected 'D' or 'E', got {criterion!r}")
    rng = np.random.default_rng(seed)
    _check_plan_size(n, n_candidates, "poses")
    theta_c = random_poses(robot, n_candidates, rng, workspace, max_cond=max_cond)
    pts_c = robot.nominal().forward(theta_c)  # where the controller (nominal model) means to go
    Jc, base = _candidate_rows(robot, Measurements.from_positions(theta_c, pts_c), frame, fit, n)

    sel_arr = _optimal_design(Jc, n, criterion, exchange_passes)
    theta = theta_c[sel_arr]
    idf = identifiability(robot, Measurements.from_positions(theta, pts_c[sel_arr]), base, frame=frame)
    return PosePlan(theta=theta, points=pts_c[sel_arr],
                    **_design_stats(Jc, sel_arr, criterion, base, idf, n_random, noise_mm, rng))


def _check_plan_size(n: int, n_candidates: int, what: str) -> None:
    if n_candidates < n:
        raise ParameterError(f"{n} {what} cannot be chosen from {n_candidates} candidates; give more "
                             "candidates (--candidates) or fewer " + what)


def _candidate_rows(robot: DeltaRobot, meas: Measurements, frame: bool, fit: str | Iterable[str] | None,
                    n: int) -> tuple[NDArray[np.float64], list[str]]:
    """The identification rows of every candidate measurement, ``(n_candidates, k, p)`` (k = 3
    for positions, 1 for distances), scaled by the parameters' RMS position effect, for the base
    parameter set found on all candidates (or the explicit ``fit``, which must be identifiable);
    checks that ``n`` measurements give more equations than parameters."""
    pos = meas.n_positions > 0
    what, k, unit = ("positions", 3, "poses") if pos else ("distances", 1, "pairs")
    model = _Model(robot, meas, np.eye(3) if frame else None)
    full = np.concatenate([robot.errors.as_vector(), np.zeros(6 if frame else 0)])
    explicit = resolve_names(fit, frame=frame)
    names = explicit or parameter_candidates(frame)
    idx = [model.full_names().index(name) for name in names]
    Jfull = model.jacobian(full)[:, idx]
    scale = model.position_effect(full)[idx]
    idf_all = _analyse(Jfull, scale, names, 1e-8, f"the measured {what}")
    if explicit is not None and not idf_all.full_rank:
        raise ParameterError(
            f"the chosen parameters cannot all be identified from {what}: "
            + "; ".join(f"{d.direction} ({d.acts_as})" for d in idf_all.dependencies)
        )
    base = list(idf_all.base)
    p = len(base)
    if k * n <= p:
        each = "3 equations" if k == 3 else "1 equation"
        raise ParameterError(f"{p} base parameters need at least {p // k + 1} {unit} ({each} each), got n={n}")
    bidx = [names.index(b) for b in base]
    Jc = (Jfull[:, bidx] / np.where(scale[bidx] > 0, scale[bidx], 1.0)).reshape(-1, k, p)
    return Jc, base


def plan_pairs(
    robot: DeltaRobot,
    n: int = 60,
    *,
    length_mm: float | None = None,
    fit: str | Iterable[str] | None = None,
    criterion: str = "D",
    workspace: Workspace | None = None,
    n_candidates: int = 3000,
    n_random: int = 50,
    noise_mm: float = 0.01,
    seed: int | None = 0,
    max_cond: float = 20.0,
    exchange_passes: int = 3,
) -> PairPlan:
    """Choose ``n`` well-conditioned pairs of poses for distance measurements.

    The counterpart of :func:`plan_poses` for a ball bar or a measured artefact: candidates are
    ``n_candidates`` random pairs (:func:`random_pairs`; with ``length_mm`` the two nominal tool
    positions are that far apart, as a bar of fixed length needs), each gives one equation (its
    distance), the base parameter set is what distances can identify on all candidates (they
    cannot see ``dd`` or a rigid motion of the whole workspace), and the design is the same D-
    or E-optimal greedy selection and exchange. The result compares the plan with ``n_random``
    sets of ``n`` random candidate pairs.
    """
    if criterion not in ("D", "E"):
        raise ParameterError(f"criterion: expected 'D' or 'E', got {criterion!r}")
    rng = np.random.default_rng(seed)
    _check_plan_size(n, n_candidates, "pairs")
    ta, tb = random_pairs(robot, n_candidates, rng, workspace, length_mm=length_mm, max_cond=max_cond)
    nominal = robot.nominal()  # the pairs are placed (and length_mm apart) on the nominal robot
    pa, pb = nominal.forward(ta), nominal.forward(tb)
    meas_c = Measurements.from_distances(ta, tb, np.linalg.norm(pa - pb, axis=-1))
    Jc, base = _candidate_rows(robot, meas_c, False, fit, n)
    sel = _optimal_design(Jc, n, criterion, exchange_passes)
    idf = identifiability(robot, meas_c.subset(distances=sel), base)
    return PairPlan(theta_a=ta[sel], theta_b=tb[sel], points_a=pa[sel], points_b=pb[sel],
                    length_mm=None if length_mm is None else float(length_mm),
                    **_design_stats(Jc, sel, criterion, base, idf, n_random, noise_mm, rng))


def _optimal_design(Jc: NDArray[np.float64], n: int, criterion: str, exchange_passes: int) -> NDArray[np.int64]:
    """Indices of ``n`` of the candidates whose stacked rows ``Jc (n_candidates, k, p)`` (k rows
    each: 3 for a position, 1 for a distance) maximise ``log det(J^T J)`` (``'D'``) or its
    smallest eigenvalue (``'E'``): greedy selection, then Fedorov exchange passes."""
    p = Jc.shape[-1]
    JcT = Jc.transpose(0, 2, 1)
    outer = JcT @ Jc  # (n_candidates, p, p): each candidate's information

    def objective(M: NDArray, crit: str) -> float:
        if crit == "D":
            sign, ld = np.linalg.slogdet(M)
            return ld if sign > 0 else -math.inf
        return float(np.linalg.eigvalsh(M)[0])

    def batch_objective(M: NDArray, crit: str) -> NDArray:
        """Objective of ``M`` plus each candidate's information (D: up to the constant log det M,
        by the determinant lemma)."""
        if crit == "D":
            A = (Jc @ np.linalg.inv(M)) @ JcT + np.eye(Jc.shape[1])
            return np.linalg.slogdet(A)[1]
        # E: screen by the log-det gain, then exact smallest eigenvalues of the 200 best
        gain = batch_objective(M + eps * np.eye(p), "D")
        gain[sel] = -np.inf
        top = np.argsort(gain)[-200:]
        out = np.full(len(Jc), -np.inf)
        out[top] = np.linalg.eigvalsh(M[None] + outer[top])[:, 0]
        return out

    # greedy start (regularised log det: one candidate has rank k < p), then Fedorov exchange
    eps = 1e-6 * np.trace(outer.sum(0)) / len(Jc) / p
    M = eps * np.eye(p)
    sel: list[int] = []
    for _ in range(n):
        val = batch_objective(M, "D")
        val[sel] = -np.inf
        k = int(np.argmax(val))
        sel.append(k)
        M = M + outer[k]
    M = M - eps * np.eye(p)
    for _ in range(exchange_passes):
        improved = False
        for pos in range(n):
            M_minus = M - outer[sel[pos]]
            cur = objective(M, criterion)
            val = batch_objective(M_minus + eps * np.eye(p) if criterion == "D" else M_minus, criterion)
            val[sel] = -np.inf
            k_new = int(np.argmax(val))
            M_new = M_minus + outer[k_new]
            if objective(M_new, criterion) > cur + 1e-9 * max(1.0, abs(cur)):
                sel[pos] = k_new
                M = M_new
                improved = True
        if not improved:
            break
    return np.array(sel)


def _design_stats(Jc: NDArray[np.float64], sel: NDArray[np.int64], criterion: str, base: Sequence[str],
                  idf: "Identifiability", n_random: int, noise_mm: float,
                  rng: np.random.Generator) -> dict[str, Any]:
    """The design's conditioning next to ``n_random`` random sets of as many candidates (the
    fields of :class:`_PlanStats`)."""
    n, p = len(sel), Jc.shape[-1]
    smin, ld, pred = _info_stats(Jc, sel, noise_mm)
    r_cond, r_smin, r_ld, r_pred = [], [], [], []
    for _ in range(n_random):
        rs = rng.choice(len(Jc), n, replace=False)
        a, b, c = _info_stats(Jc, rs, noise_mm)
        r_cond.append(_cond_unit_columns(Jc[rs].reshape(-1, p)))
        r_smin.append(a)
        r_ld.append(b)
        r_pred.append(c)
    return dict(criterion=criterion, fitted=list(base), identifiability=idf, sigma_min=smin, logdet=ld,
                predicted_rms_mm=pred, random_cond=np.array(r_cond), random_sigma_min=np.array(r_smin),
                random_logdet=np.array(r_ld), random_predicted_rms_mm=np.array(r_pred),
                n_candidates=len(Jc), noise_mm=noise_mm)


def _cond_unit_columns(J: NDArray[np.float64]) -> float:
    """Condition number of ``J`` with unit-norm columns. For position rows of equal sigma this is
    the scaling of :func:`identifiability` (the position effect is the column norm over sqrt(n))."""
    sv = np.linalg.svd(J / np.linalg.norm(J, axis=0), compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf


# =========================================================================== simulation
@dataclass(frozen=True)
class SimulatedMeasurements:
    """Synthetic measurements and what went into them.

    Attributes
    ----------
    measurements : Measurements
    true_positions_mm : ndarray, (n, 3) or (m, 2, 3)
        Exact tool positions of the actual robot (instrument frame for positions).
    outlier_rows : ndarray of int
        0-based rows replaced by outliers.
    """

    measurements: Measurements
    true_positions_mm: NDArray[np.float64]
    outlier_rows: NDArray[np.int64]


def _outliers(rng: np.random.Generator, n: int, fraction: float) -> NDArray[np.int64]:
    if not 0.0 <= fraction < 1.0:
        raise ParameterError(f"outlier fraction must be in [0, 1), got {fraction}")
    k = int(round(fraction * n))
    return np.sort(rng.choice(n, k, replace=False)) if k else np.zeros(0, np.int64)


def simulate_positions(
    robot: DeltaRobot,
    theta: ArrayLike,
    *,
    noise_mm: float = 0.01,
    rng: np.random.Generator | int | None = None,
    outlier_fraction: float = 0.0,
    outlier_mm: tuple[float, float] = (2.0, 8.0),
    frame: InstrumentFrame | None = None,
) -> SimulatedMeasurements:
    """Position measurements of the actual ``robot`` at commanded ``theta (n, 3)`` rad: exact
    forward kinematics, optionally moved into an instrument ``frame``, plus normal noise of
    ``noise_mm`` per coordinate; ``outlier_fraction`` of the rows get an extra error of a random
    direction and a length uniform in ``outlier_mm``."""
    rng = np.random.default_rng(rng)
    th = as_batch3(theta, "theta").reshape(-1, 3)
    T = robot.forward(th)
    if frame is not None:
        T = frame.apply(T)
    m = T + rng.normal(0.0, noise_mm, T.shape)
    rows = _outliers(rng, len(th), outlier_fraction)
    if rows.size:
        d = rng.normal(size=(rows.size, 3))
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        m[rows] += d * rng.uniform(*outlier_mm, rows.size)[:, None]
    sigma = np.full(len(th), noise_mm) if noise_mm > 0 else None
    return SimulatedMeasurements(Measurements.from_positions(th, m, sigma), T, rows)


def simulate_distances(
    robot: DeltaRobot,
    theta_a: ArrayLike,
    theta_b: ArrayLike,
    *,
    noise_mm: float = 0.01,
    rng: np.random.Generator | int | None = None,
    outlier_fraction: float = 0.0,
    outlier_mm: tuple[float, float] = (2.0, 8.0),
) -> SimulatedMeasurements:
    """Distance measurements between the tool positions of the actual ``robot`` at ``theta_a``
    and ``theta_b`` (rad), with normal noise ``noise_mm`` and optional outliers (a signed error of
    a length uniform in ``outlier_mm``)."""
    rng = np.random.default_rng(rng)
    ta = as_batch3(theta_a, "theta_a").reshape(-1, 3)
    tb = as_batch3(theta_b, "theta_b").reshape(-1, 3)
    if ta.shape != tb.shape:
        raise ParameterError(f"theta_a and theta_b: shapes {ta.shape} and {tb.shape} differ")
    TA, TB = robot.forward(ta), robot.forward(tb)
    d = np.linalg.norm(TA - TB, axis=-1) + rng.normal(0.0, noise_mm, len(ta))
    rows = _outliers(rng, len(ta), outlier_fraction)
    if rows.size:
        d[rows] += rng.choice([-1.0, 1.0], rows.size) * rng.uniform(*outlier_mm, rows.size)
    sigma = np.full(len(ta), noise_mm) if noise_mm > 0 else None
    return SimulatedMeasurements(Measurements.from_distances(ta, tb, d, sigma),
                                 np.stack([TA, TB], axis=1), rows)
