"""The measurement-kind protocol: :class:`MeasurementKind`, the rows of one kind
(:class:`MeasurementRows`), a check on the start robot (:class:`RowCheck`) and the registry
(:data:`MEASUREMENT_KINDS`, :func:`register_measurement_kind`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...exceptions import InputFileError, ParameterError

__all__ = [
    "MEASUREMENT_KINDS",
    "MeasurementError",
    "MeasurementKind",
    "MeasurementRows",
    "RowCheck",
    "measurement_kind",
    "register_measurement_kind",
]

#: Rows listed per kind in a message.
_MAX_LISTED = 5


class MeasurementError(InputFileError):
    """A measurement row is invalid (non-finite value, bad sigma, too few rows); the message
    names the rows."""


def _checked(name: str, a: Any, rows: int | None, width: int | None, default: float | None = None) -> NDArray[np.float64]:
    """``a`` as a read-only float array of shape ``(rows, width)`` (``(rows,)`` without a width;
    any number of rows for ``rows=None``); ``default`` fills an empty or scalar array."""
    a = np.array(a, dtype=np.float64)
    if default is not None and a.size == 0 and rows:
        a = np.full(rows, default)
    if default is not None and a.ndim == 0:
        a = np.full(rows or 0, float(a))
    want = (rows if rows is not None else "n",) + ((width,) if width else ())
    ok = a.ndim == len(want) and (width is None or a.shape[-1] == width) and (rows is None or a.shape[0] == rows)
    if not ok:
        shape = "(" + ", ".join(map(str, want)) + ("," if len(want) == 1 else "") + ")"
        raise MeasurementError(f"{name}: expected shape {shape}, got {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class MeasurementRows:
    """The rows of one measurement kind (mm and rad).

    Attributes
    ----------
    kind : MeasurementKind
    theta : ndarray, (n_poses, n, 3), rad
        Commanded driving angles, pose by pose (``theta[0]``: the first pose of every row).
    values : ndarray, (n, n_equations), mm
        The measured values, one column per scalar equation.
    sigma : ndarray, (n,), mm
        Standard deviation of each measured value of a row.
    labels : tuple of str
        Where each row came from (``'meas.csv: data row 3 (line 5)'``), used in every message.
    tags : tuple of str
        A kind's own name for each row's group (a probe row's surface), or ``()`` for a kind
        without one.
    options : object
        The kind's own settings for these rows (a probe's surface offsets), or None; rows of one
        kind combine only with equal options.
    """

    kind: "MeasurementKind"
    theta: NDArray[np.float64]
    values: NDArray[np.float64]
    sigma: NDArray[np.float64]
    labels: tuple[str, ...]
    tags: tuple[str, ...] = ()
    options: Any = None

    def __len__(self) -> int:
        return len(self.labels)

    def select(self, rows: ArrayLike | None = None) -> "MeasurementRows":
        """The rows selected by a boolean mask or an index array (None: all)."""
        idx = np.arange(len(self)) if rows is None else np.arange(len(self))[rows]
        return MeasurementRows(self.kind, _frozen(self.theta[:, idx]), _frozen(self.values[idx]),
                               _frozen(self.sigma[idx]), tuple(self.labels[k] for k in idx),
                               tuple(self.tags[k] for k in idx) if self.tags else (), self.options)

    def with_options(self, options: Any) -> "MeasurementRows":
        """The same rows with the kind's own settings ``options``."""
        return MeasurementRows(self.kind, self.theta, self.values, self.sigma, self.labels, self.tags, options)

    @staticmethod
    def concat(parts: Sequence["MeasurementRows"]) -> "MeasurementRows":
        """The rows of ``parts`` (all of one kind), in order."""
        if len(parts) == 1:
            return parts[0]
        options = [p.options for p in parts if p.options is not None]
        if any(o != options[0] for o in options[1:]):
            raise MeasurementError(f"{parts[0].kind.name} rows with different settings cannot be combined: "
                                   + "; ".join(map(str, dict.fromkeys(map(repr, options)))))
        tagged = any(p.tags for p in parts)
        return MeasurementRows(
            parts[0].kind,
            _frozen(np.concatenate([p.theta for p in parts], axis=1)),
            _frozen(np.concatenate([p.values for p in parts])),
            _frozen(np.concatenate([p.sigma for p in parts])),
            sum((p.labels for p in parts), ()),
            sum((p.tags or parts[0].kind.default_tags(len(p)) for p in parts), ()) if tagged else (),
            options[0] if options else None,
        )

    @property
    def measured(self) -> NDArray[np.float64]:
        """The measured values in the kind's own shape, ``(n,) + kind.value_shape``."""
        return self.values.reshape((len(self),) + self.kind.value_shape)


def _frozen(a: NDArray) -> NDArray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class RowCheck:
    """A check of one kind's rows on the start robot: the rows that fail it, how each is
    described, and the exception and text of the message that names them."""

    exc_type: type[Exception]
    what: str
    bad: NDArray[np.bool_]
    detail: Callable[[int], str] | None = None
    hint: str = ""


class MeasurementKind:
    """What a kind of measurement row is and how the calibration uses it.

    A subclass sets the class attributes and implements :meth:`predict` and :meth:`jacobian`;
    parsing, checking, labels, simulation and the start-robot checks have defaults built on them.
    Register an instance with :func:`register_measurement_kind`: :func:`read_measurements` then
    recognises its files by their header, and every part of the calibration (the fit, outliers,
    identifiability, simulation, planning) handles its rows.

    A row has ``n_poses`` commanded poses (three driving angles each, degrees in a file, rad
    internally) and ``n_equations`` measured values (mm), each with the row's ``sigma_mm``.
    """

    #: The kind's name: its registry key, :attr:`Outlier.kind`, the noun of messages
    #: (``'position row(s)'``).
    name: str = ""
    #: The plural of messages and of default labels (``'the measured positions'``,
    #: ``'positions row 3'``).
    plural: str = ""
    #: The three driving-angle columns (degrees) of each pose of a row.
    pose_columns: tuple[tuple[str, str, str], ...] = (("theta1_deg", "theta2_deg", "theta3_deg"),)
    #: The measured-value columns (mm), one per scalar equation.
    value_columns: tuple[str, ...] = ()
    #: Optional columns: ``sigma_mm``, the standard deviation of each measured value.
    optional_columns: tuple[str, ...] = ("sigma_mm",)
    #: One name per pose for messages: ``('A', 'B')`` gives ``'thetaA (...) deg, thetaB (...) deg'``.
    pose_names: tuple[str, ...] = ("",)
    #: Names of the arrays of :meth:`rows` (one per pose, the values, sigma), quoted by shape errors.
    theta_arrays: tuple[str, ...] = ("theta",)
    value_array: str = "values"
    sigma_array: str = "sigma"
    #: Shape of one row's values in the array interface (``(3,)`` for points, ``()`` for a scalar).
    value_shape: tuple[int, ...] = ()
    #: Whether the values are measured in the instrument's frame (predicted through it).
    sees_frame: bool = False
    #: The pose whose tool position a row measures (3 values in the instrument frame): such rows
    #: locate the instrument frame; None for a kind that cannot.
    frame_pose: int | None = None
    #: What a measurement plan of these rows chooses.
    plan_unit: str = "poses"
    #: The rank tolerance :func:`~deltacomp.calibration.calibrate` uses by default when rows of
    #: this kind are present (the largest of the kinds'): a kind whose rows see some directions
    #: only faintly (a flat-surface probe) raises it so that the fit does not wander along them.
    fit_rtol: float = 1e-8
    #: Whether too few rows of this kind for the automatic parameter choice give a fit of the
    #: directions they see best (``calibrate``'s capping, ``CalibrationResult.capped``) instead
    #: of a refusal: a probe's few triggers, as a firmware fits them; not positions or distances
    #: (a capped fit of a few positions was measured worse than no calibration).
    capped_fit: bool = False

    # ------------------------------------------------------------------ shape
    @property
    def n_poses(self) -> int:
        return len(self.pose_columns)

    @property
    def n_equations(self) -> int:
        """Scalar equations per row."""
        return len(self.value_columns)

    @property
    def columns(self) -> tuple[str, ...]:
        """The required CSV columns: the angles of every pose, then the measured values."""
        return tuple(c for pose in self.pose_columns for c in pose) + tuple(self.value_columns)

    def pose_columns_for(self, family=None) -> tuple[tuple[str, str, str], ...]:
        """:attr:`pose_columns` for the driving variables of ``family`` (a robot family or a
        robot; None: the rotary Delta, whose column names the kinds declare): a linear Delta's
        ``carriage1_mm..carriage3_mm`` (``carriageA1_mm..`` for the pose ``A`` of a row of two)."""
        from .._family import rename_pose_columns

        return rename_pose_columns(self.pose_columns, self.pose_names, family)

    def columns_for(self, family=None) -> tuple[str, ...]:
        """:attr:`columns` for the driving variables of ``family`` (see :meth:`pose_columns_for`)."""
        return tuple(c for pose in self.pose_columns_for(family) for c in pose) + tuple(self.value_columns)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

    def __reduce__(self):
        # a registered kind is copied and unpickled as the registered instance itself
        if MEASUREMENT_KINDS.get(self.name) is self:
            return (measurement_kind, (self.name,))
        return super().__reduce__()

    # ------------------------------------------------------------------ the model
    def predict(self, tool: NDArray[np.float64], frame) -> NDArray[np.float64]:
        """The predicted values ``(n, n_equations)`` mm from the tool positions ``(n_poses, n, 3)``
        mm at the rows' poses; ``frame`` is the :class:`InstrumentFrame` (None without one, and
        always None for a kind that does not see it)."""
        raise NotImplementedError

    def jacobian(self, tool: NDArray[np.float64], dtool: NDArray[np.float64], frame):
        """Derivatives of :meth:`predict`: ``dtool (n_poses, n, 3, q)`` is ``dT/de`` of the tool
        positions by the ``q`` error parameters. Returns the derivative by the error parameters
        ``(n, n_equations, q)`` and by the six frame parameters ``(n, n_equations, 6)`` (None
        without a frame)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ kind-owned parameters
    # A kind may own nuisance parameters (a probe's surface heights and tilts): the model appends
    # them to the parameter vector after the robot's (and the frame's), the fit estimates them
    # with the robot, the results report them by name. The defaults: none, and the plain
    # predict / jacobian above.
    def nuisance(self, rows: MeasurementRows) -> tuple[tuple[str, str], ...]:
        """The kind's own parameters for ``rows``: ``(name, unit)`` pairs (unit ``'mm'`` or
        ``'rad'``), in their order in the parameter vector."""
        return ()

    def held_nuisance(self, rows: MeasurementRows) -> tuple[str, ...]:
        """Names among :meth:`nuisance` held at their start values, never fitted (a probe's
        level surfaces: their tilts); none by default."""
        return ()

    def nuisance_start(self, rows: MeasurementRows, tool: NDArray[np.float64]) -> NDArray[np.float64]:
        """Start values ``(k,)`` of :meth:`nuisance` from the start robot's tool positions
        ``(n_poses, n, 3)`` mm at the rows' poses."""
        return np.zeros(0)

    def predict_rows(self, rows: MeasurementRows, tool: NDArray[np.float64], frame,
                     p: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`predict` for ``rows`` with the kind's own parameter values ``p (k,)``."""
        return self.predict(tool, frame)

    def jacobian_rows(self, rows: MeasurementRows, tool: NDArray[np.float64], dtool: NDArray[np.float64],
                      frame, p: NDArray[np.float64]):
        """:meth:`jacobian` for ``rows``, plus the derivative by the kind's own parameters
        ``(n, n_equations, k)`` (None without any)."""
        return (*self.jacobian(tool, dtool, frame), None)

    def default_tags(self, n: int) -> tuple[str, ...]:
        """The tags of ``n`` rows given without any (a kind that uses tags overrides it)."""
        return ()

    def generic_rows(self, robot, rows: MeasurementRows, theta: Sequence[NDArray[np.float64]]) -> MeasurementRows:
        """Rows of this kind at generic poses ``theta`` (one ``(n, 3)`` rad array per pose, random
        in the workspace) like ``rows``, for the rank the kind could reach with enough rows."""
        return self.rows(*theta, values=self.observe(robot, *theta, unreachable="nan"))

    def observe(self, robot, *theta: ArrayLike, frame=None, unreachable: str = "raise") -> NDArray[np.float64]:
        """What ``robot`` (exactly) gives for rows at the commanded poses ``theta`` (one ``(n, 3)``
        rad array per pose): ``(n,) + value_shape`` mm."""
        tool = np.stack([robot.forward(t, unreachable=unreachable) for t in theta])
        return self.natural(self.predict(tool, frame if self.sees_frame else None))

    def natural(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """Values ``(n, n_equations)`` in the kind's own shape ``(n,) + value_shape``."""
        return values.reshape(values.shape[:1] + self.value_shape)

    # ------------------------------------------------------------------ rows
    def default_labels(self, n: int) -> tuple[str, ...]:
        return tuple(f"{self.plural} row {k + 1}" for k in range(n))

    def pose_label(self, j: int, row: int) -> str:
        """``'position row 3'``, ``'distance row (pose A) 3'`` (0-based pose and row)."""
        pose = f" (pose {self.pose_names[j]})" if self.n_poses > 1 else ""
        return f"{self.name} row{pose} {row + 1}"

    def describe_poses(self, theta: NDArray[np.float64], family=None) -> str:
        """A row's commanded poses ``(n_poses, 3)`` rad for messages: ``'theta (40, 40, 40) deg'``
        (another family's driving variables in their unit: ``'carriage (212, 212, 212) mm'``)."""
        if family is not None:
            from .._family import describe_driving, is_rotary

            if not is_rotary(family):
                return ", ".join(describe_driving(t, family, name) for name, t in zip(self.pose_names, theta))
        return ", ".join(
            f"theta{name} ({', '.join(f'{v:.6g}' for v in np.degrees(t))}) deg"
            for name, t in zip(self.pose_names, theta)
        )

    def rows(self, *theta: ArrayLike, values: ArrayLike, sigma: ArrayLike | None = None,
             labels: Sequence[str] | None = None) -> MeasurementRows:
        """Rows of this kind: one ``(n, 3)`` rad array per pose, the measured ``values``
        ``(n,) + value_shape`` mm, ``sigma`` (scalar or ``(n,)``, default 1 mm) and labels
        (default ``'<plural> row k'``)."""
        if len(theta) != self.n_poses:
            raise MeasurementError(
                f"{self.name} rows: expected {self.n_poses} array(s) of commanded angles "
                f"({', '.join(self.theta_arrays)}), got {len(theta)}")
        n = np.asarray(theta[0], dtype=float).shape[:1]
        sig = np.ones(n) if sigma is None else np.broadcast_to(np.asarray(sigma, float), n)
        return self._rows(theta, values, sig, tuple(labels) if labels is not None else ())

    def _rows(self, theta: Sequence[Any], values: Any, sigma: Any, labels: tuple[str, ...]) -> MeasurementRows:
        """:meth:`rows` from raw arrays (shape checks quote the arrays' names; an empty or scalar
        sigma is filled with 1 mm or the scalar)."""
        th = [_checked(self.theta_arrays[0], theta[0], None, 3)]
        n = len(th[0])
        th += [_checked(name, t, n, 3) for name, t in zip(self.theta_arrays[1:], theta[1:])]
        width = self.value_shape[0] if self.value_shape else None
        v = _checked(self.value_array, values, n, width)
        s = _checked(self.sigma_array, sigma, n, None, default=1.0)
        labels = labels or self.default_labels(n)
        if len(labels) != n:
            raise MeasurementError("one label per measurement row is needed")
        return MeasurementRows(self, _frozen(np.stack(th)), v.reshape(n, self.n_equations), s, labels)

    def from_table(self, table, family=None) -> MeasurementRows:
        """The rows of a CSV table with this kind's columns (degrees and mm, optional
        ``sigma_mm``; the driving columns of ``family``, default the rotary Delta's). Every row
        with an empty, non-numeric or non-finite cell is listed in one
        :class:`MeasurementError`, with its data row and line."""
        from .._family import to_library

        names = list(self.columns_for(family)) + (["sigma_mm"] if table.has("sigma_mm") else [])
        values = _table_values(table, names)
        p, k = self.n_poses, self.n_equations
        theta = [to_library(values[:, 3 * j : 3 * j + 3], family) for j in range(p)]
        measured = self.natural(values[:, 3 * p : 3 * p + k])
        sigma = values[:, -1] if table.has("sigma_mm") else None
        return self.rows(*theta, values=measured, sigma=sigma, labels=[table.where(r) for r in range(len(table))])

    def value_checks(self, rows: MeasurementRows) -> list[tuple[str, NDArray[np.bool_]]]:
        """Checks of the measured values beyond finiteness and sigma: ``(what, bad rows)`` pairs,
        e.g. ``('distance row(s) with distance_mm <= 0', ...)``."""
        return []

    # ------------------------------------------------------------------ on the start robot
    def row_error(self, r: NDArray[np.float64]) -> NDArray[np.float64]:
        """Size of each row's residual ``(n, n_equations)`` mm: its norm, ``(n,)``."""
        return np.abs(r[:, 0]) if r.shape[-1] == 1 else np.linalg.norm(r, axis=-1)

    def deviation(self, rows: MeasurementRows, tool: NDArray[np.float64], frame) -> NDArray[np.float64]:
        """How far each row is from the start robot's prediction (tool positions ``tool`` at its
        poses, ``frame`` the first frame estimate or None), ``(n,)`` mm."""
        return self.row_error(self.predict(tool, frame) - rows.values)

    def robot_checks(self, rows: MeasurementRows, tool: NDArray[np.float64], chains, frame, **family) -> list[RowCheck]:
        """Kind-specific checks of the rows on the start robot (``chains``), after the common
        ones (angles in range, poses reachable and on the working branch), before the deviation.
        For a robot of another family than the rotary Delta the keyword ``family`` gives it."""
        return []

    # ------------------------------------------------------------------ simulation
    def outlier_offsets(self, rng: np.random.Generator, count: int, size_mm: tuple[float, float]) -> NDArray[np.float64]:
        """Errors of simulated outlier rows ``(count, n_equations)``: a random direction (a random
        sign for one equation) times a length uniform in ``size_mm``."""
        if self.n_equations == 1:
            return (rng.choice([-1.0, 1.0], count) * rng.uniform(*size_mm, count))[:, None]
        d = rng.normal(size=(count, self.n_equations))
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return d * rng.uniform(*size_mm, count)[:, None]


def _table_values(table, names: list[str]) -> NDArray[np.float64]:
    """The named columns of ``table`` as floats ``(rows, len(names))``; every row with a bad cell is
    listed in one :class:`MeasurementError`."""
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
    return values


#: The registered measurement kinds by name, in registration order (the order of their rows in
#: every :class:`~deltacomp.calibration.Measurements`, its residuals and its messages).
MEASUREMENT_KINDS: dict[str, MeasurementKind] = {}


def register_measurement_kind(kind: MeasurementKind, *, replace: bool = False) -> MeasurementKind:
    """Make ``kind`` known to the calibration (:data:`MEASUREMENT_KINDS`); returns it.

    Raises :class:`~deltacomp.ParameterError` for an inconsistent kind, a name already taken
    (unless ``replace``) or the columns of another kind.
    """
    if not isinstance(kind, MeasurementKind):
        raise ParameterError(f"a measurement kind must be a MeasurementKind, got {type(kind).__name__}")
    problems = []
    if not (kind.name and kind.plural):
        problems.append("a name and a plural are needed")
    if not (kind.n_poses >= 1 and len(kind.theta_arrays) == len(kind.pose_names) == kind.n_poses):
        problems.append("one entry of theta_arrays and pose_names per pose of pose_columns is needed")
    if any(len(p) != 3 for p in kind.pose_columns):
        problems.append("each pose needs three angle columns")
    if kind.n_equations < 1 or math.prod(kind.value_shape) != kind.n_equations:
        problems.append("value_columns must give one column per value of value_shape (at least one)")
    if kind.frame_pose is not None and not (kind.n_equations == 3 and 0 <= kind.frame_pose < kind.n_poses
                                            and kind.sees_frame):
        problems.append("a frame_pose needs 3 values (a point) measured in the instrument frame")
    if problems:
        raise ParameterError(f"measurement kind {kind.name!r}: " + "; ".join(problems))
    if kind.name in MEASUREMENT_KINDS and not replace:
        raise ParameterError(f"a measurement kind named {kind.name!r} is registered already")
    for other in MEASUREMENT_KINDS.values():
        if other.name != kind.name and set(other.columns) == set(kind.columns):
            raise ParameterError(f"measurement kind {kind.name!r} has the columns of {other.name!r}")
    MEASUREMENT_KINDS[kind.name] = kind
    return kind


def measurement_kind(kind: str | MeasurementKind) -> MeasurementKind:
    """The registered kind of that name (or the kind itself, which must be registered)."""
    name = kind.name if isinstance(kind, MeasurementKind) else kind
    try:
        return MEASUREMENT_KINDS[name]
    except KeyError:
        raise ParameterError(
            f"unknown measurement kind {name!r}; registered: {', '.join(MEASUREMENT_KINDS)} "
            "(register_measurement_kind)") from None
