"""Measurements: reading and validating measurement files, row labels, the rows' messages.

Two kinds of rows (mm and rad internally, degrees in the files):

* 3-D tool positions ``theta1_deg,theta2_deg,theta3_deg,x_mm,y_mm,z_mm[,sigma_mm]``
  (:data:`POSITION_COLUMNS`);
* distances between the tool positions of two poses ``thetaA1_deg..thetaA3_deg,
  thetaB1_deg..thetaB3_deg,distance_mm[,sigma_mm]`` (:data:`DISTANCE_COLUMNS`).

Every row keeps a label (file, data row, line) that every message about it names
(:func:`_raise_rows`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..exceptions import InputFileError, UnreachableError
from ..io import CsvTable, read_csv

__all__ = [
    "POSITION_COLUMNS",
    "DISTANCE_COLUMNS",
    "MeasurementError",
    "Measurements",
    "read_measurements",
    "measurements_from_table",
]

THETA_COLUMNS = ["theta1_deg", "theta2_deg", "theta3_deg"]
POINT_COLUMNS = ["x_mm", "y_mm", "z_mm"]
#: Columns of a position measurement file (``sigma_mm`` optional).
POSITION_COLUMNS = THETA_COLUMNS + POINT_COLUMNS
THETA_A_COLUMNS = ["thetaA1_deg", "thetaA2_deg", "thetaA3_deg"]
THETA_B_COLUMNS = ["thetaB1_deg", "thetaB2_deg", "thetaB3_deg"]
#: Columns of a distance measurement file (``sigma_mm`` optional).
DISTANCE_COLUMNS = THETA_A_COLUMNS + THETA_B_COLUMNS + ["distance_mm"]

_MAX_LISTED = 5


class MeasurementError(InputFileError):
    """A measurement row is invalid (non-finite value, bad sigma, too few rows); the message
    names the rows."""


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
