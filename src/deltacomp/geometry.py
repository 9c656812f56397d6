"""Robot description: nominal geometry, per-chain error parameters and the robot TOML file.

Notation follows Shang et al. (2019), section 2 and eqs. (6)-(12):

* ``r1``, ``r2`` -- circumradius of the fixed and of the moving platform (mm);
* ``a`` -- driving arm length A_i B_i (mm); ``c`` -- driven arm (parallelogram) length B_i C_i (mm);
* ``d`` -- offset PN of the tool point below the moving platform centre (mm);
* ``alpha_i`` -- angle of chain i about the global Y axis (rad), nominally 0, 120, 240 deg.

Error parameters (:class:`ErrorParams`), each one value per chain i = 1..3 except ``dd``:

* ``dr1, dr2, da, dc`` (mm), ``dalpha`` (rad) -- dimension errors, eq. (7);
* ``Re`` (mm) -- revolute joint clearance, an equivalent driving-arm length change, eq. (9);
* ``dtheta`` (rad) -- driving error, the actual arm angle is the command plus ``dtheta``, eq. (10);
* ``rho`` (mm) -- spherical joint clearance, an equivalent driven-arm length change, eq. (12);
* ``dd`` (mm) -- error of the tool offset ``d``.

The *actual* chain i therefore has ``r1 + dr1_i``, ``r2 + dr2_i``, ``a + da_i + Re_i``,
``c + dc_i + rho_i`` and is rotated as a whole (base and platform joint together, eq. 6) to
``alpha_i + dalpha_i``; the tool is ``d + dd`` below the platform centre.

Units inside the library are millimetres and radians; the TOML file spells units in its keys.

Validity bounds (the constructor, :class:`ErrorParams` and the robot file refuse anything
outside them with a :class:`~deltacomp.ParameterError` or :class:`~deltacomp.RobotFileError`
naming the key and chain): every value a real number (a string such as ``"120"`` is refused,
never parsed); lengths, nominal and effective, at most :data:`MAX_LENGTH_MM` (1 km); chain
angles within one turn (``|alpha_i| <= 360 deg``: refused beyond, not wrapped) and, as
effective angles ``alpha_i + dalpha_i``, at least :data:`MIN_CHAIN_SEPARATION_RAD` (1 deg)
apart modulo a turn; angle errors (``dalpha``, ``dtheta``) at most :data:`MAX_ANGLE_ERROR_RAD`
(0.5 rad) in magnitude.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field, make_dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import kinematics as _kin
from .families import get_family
from ._chains import ChainArrays, param_table
from .exceptions import ParameterError, RobotFileError
from .frames import PAPER_FRAME, MachineFrame
from .parameters import PLUGINS_ENV, REGISTRY

# The one-point inverse's names (see DeltaRobot.inverse): bound once, looked up as globals.
_NDARRAY = np.ndarray
_F64 = _kin.F64
_OUTWARD = "outward"
_RAISE = "raise"
_POINT_INVERSE = _kin._backends.POINT_INVERSE  # emptied, never replaced
_scoped_backend = _kin._backends._scoped.get
_KERNEL_TABLE_LOCK = threading.Lock()


class _Pin:
    """A read-only copy of a robot's kernel table and the address of its data: what the
    one-point entry point reads (an integer is cheaper to pass than an array). Copies share it
    (its table never changes); it is never pickled (the address is valid in this process)."""

    __slots__ = ("table", "address")

    def __init__(self, table: np.ndarray):
        self.table = np.array(table, dtype=np.float64, order="C").reshape(-1)
        self.table.flags.writeable = False
        self.address = self.table.ctypes.data

    def __copy__(self) -> "_Pin":
        return self

    def __deepcopy__(self, memo: dict) -> "_Pin":
        return self

    def __reduce__(self):
        raise TypeError("a kernel table's address is valid in its own process only: pickle "
                        "the robot (its __getstate__ leaves the caches out), not its __dict__")


class _KernelTableAddress:
    """``DeltaRobot._kernel_table_address``: the address of a :class:`_Pin` of the robot's
    ``_kernel_table``, made on first use into the instance dict (which then answers: a plain
    attribute lookup), with the pin beside it that keeps the memory alive.

    Only dict operations happen under the lock (the table is made before, by the robot's own,
    maybe overridden, ``_kernel_table``), and nothing else writes the two entries: the address
    always points into the pin of the same dict, also when two threads make the first call at
    once (``cached_property`` has no lock from Python 3.12)."""

    PIN = "_kernel_table_pin"

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, robot: Any, owner: type | None = None) -> Any:
        if robot is None:
            return self
        d = robot.__dict__
        if self.name not in d:
            pin = _Pin(robot._kernel_table)
            with _KERNEL_TABLE_LOCK:
                if self.name not in d:
                    d[self.PIN] = pin
                    d[self.name] = pin.address
        return d[self.name]


__all__ = [
    "MAX_LENGTH_MM",
    "MAX_CHAIN_ANGLE_RAD",
    "MIN_CHAIN_SEPARATION_RAD",
    "MAX_ANGLE_ERROR_RAD",
    "ERROR_SOURCES",
    "PER_CHAIN_SOURCES",
    "SOURCE_UNITS",
    "ChainArrays",
    "ErrorParams",
    "DeltaRobot",
    "BUILTIN_ROBOTS",
    "robot_family_name",
]

#: Per-chain error sources, in the paper's order (from :data:`deltacomp.parameters.REGISTRY`).
PER_CHAIN_SOURCES: tuple[str, ...] = REGISTRY.per_chain_names
#: All error sources (``dd`` is one value for the whole robot).
ERROR_SOURCES: tuple[str, ...] = REGISTRY.names
#: Unit of each source as a key suffix in files ("mm" or "rad").
SOURCE_UNITS: dict[str, str] = REGISTRY.units

_GEOMETRY_KEYS = ("r1_mm", "r2_mm", "a_mm", "c_mm", "d_mm", "alpha_deg", "alpha_rad")
_PAPER_GEOMETRY = dict(r1=200.0, r2=200.0, a=200.0, c=400.0, d=0.0)
_PAPER_ALPHA_DEG = (0.0, 120.0, 240.0)


#: Largest length (mm) of a robot dimension, nominal or effective (r1, r2, a, c, |d|): 1 km.
#: Beyond it the kinematics square lengths toward overflow (1e300 mm printed RuntimeWarnings);
#: no Delta robot is that large, so a bigger value is a unit or typing mistake.
MAX_LENGTH_MM = 1.0e6
#: Largest ``|alpha_i|`` (rad): one turn, 360 deg. Larger angles are refused, not wrapped, so
#: that the file's number is the robot's (and a degree/radian slip is caught).
MAX_CHAIN_ANGLE_RAD = 2.0 * math.pi
#: Smallest angle (rad) between two chains' effective angles ``alpha_i + dalpha_i`` (modulo one
#: turn): 1 deg. Coincident chains put two elbow circles on each other and leave the platform
#: undetermined (a singular robot everywhere).
MIN_CHAIN_SEPARATION_RAD = math.radians(1.0)
#: Largest ``|value|`` (rad) of an angle error source (``dalpha``, ``dtheta``): 0.5 rad (28.6
#: deg). An error of many radians is not a small error of the paper's models but a unit slip or
#: another robot.
MAX_ANGLE_ERROR_RAD = 0.5


def _is_real(v: Any) -> bool:
    """A real number (not a bool, a string, a complex or other object)."""
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, (bool, np.bool_))


def _triple(name: str, value: Any) -> tuple[float, float, float]:
    """One number (all chains) or a sequence of three, as a tuple of 3 finite floats.

    Only real numbers are accepted: strings ("120"), booleans and complex values are refused
    with the key and chain, never parsed or truncated.
    """
    if _is_real(value):
        vals = [value] * 3
    elif isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "iuf":
        vals = [value.item()] * 3
    elif isinstance(value, (np.ndarray, Sequence)) and not isinstance(value, (str, bytes)):
        items = list(value)
        if len(items) != 3 or (isinstance(value, np.ndarray) and value.ndim != 1):
            shape = np.shape(value) if isinstance(value, np.ndarray) else (len(items),)
            raise ParameterError(
                f"{name}: expected one number or a list of 3 (one per chain), got shape {shape}")
        vals = items
    else:
        raise ParameterError(f"{name}: expected a number or a list of 3 numbers, got {value!r}")
    out = []
    for i, v in enumerate(vals):
        if not _is_real(v):
            raise ParameterError(f"{name}: chain {i + 1} value {v!r} is not a number")
        f = float(v)
        if not math.isfinite(f):
            raise ParameterError(f"{name}: chain {i + 1} value {f} is not finite")
        out.append(f)
    return tuple(out)  # type: ignore[return-value]


def _finite(name: str, value: Any) -> float:
    if not _is_real(value):
        raise ParameterError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name}: value {v} is not finite")
    return v


def _check_angle_error(name: str, vals: tuple[float, ...]) -> None:
    """Refuse an angle error beyond :data:`MAX_ANGLE_ERROR_RAD` (``name``: the key)."""
    for i, v in enumerate(vals):
        if abs(v) > MAX_ANGLE_ERROR_RAD:
            where = f"chain {i + 1} value" if len(vals) == 3 else "value"
            raise ParameterError(
                f"{name}: {where} {v:g} rad is beyond the bound |error| <= {MAX_ANGLE_ERROR_RAD:g} rad "
                f"({math.degrees(MAX_ANGLE_ERROR_RAD):.1f} deg) of an angle error (degrees given as "
                "radians?)")


def _check_length(name: str, v: float, what: str = "length") -> None:
    if abs(v) > MAX_LENGTH_MM:
        raise ParameterError(f"{name}: {what} {v:g} mm is beyond {MAX_LENGTH_MM:g} mm (1 km): not a "
                             "Delta robot's size (units are mm)")


def _check_chain_angles(name: str, alpha: tuple[float, ...], unit: str = "rad", *,
                        turn: bool = True) -> None:
    """Chain angles within one turn and at least :data:`MIN_CHAIN_SEPARATION_RAD` apart
    (``alpha`` in rad; ``unit`` is how the message shows them)."""
    show = (lambda r: f"{math.degrees(r):g} deg") if unit == "deg" else (lambda r: f"{r:g} rad")
    for i, v in enumerate(alpha if turn else ()):
        # a hair of rounding slack: 360 deg converted to radians may exceed 2 pi by 1 ulp
        if abs(v) > MAX_CHAIN_ANGLE_RAD * (1 + 1e-12):
            raise ParameterError(
                f"{name}: chain {i + 1} angle {show(v)} is beyond one turn (|alpha| <= 360 deg); "
                "give it within -360..360 deg (angles are not wrapped)")
    for i in range(3):
        for j in range(i + 1, 3):
            d = abs(math.remainder(alpha[i] - alpha[j], 2.0 * math.pi))
            if d < MIN_CHAIN_SEPARATION_RAD:
                raise ParameterError(
                    f"{name}: chains {i + 1} and {j + 1} are {math.degrees(d):.3g} deg apart "
                    f"({show(alpha[i])} and {show(alpha[j])}); chains must be at least "
                    f"{math.degrees(MIN_CHAIN_SEPARATION_RAD):g} deg apart (coincident chains leave "
                    "the platform undetermined)")


class _ErrorParamsMethods:
    """The methods of :class:`ErrorParams` and the other families' error classes (their fields
    come from a registry, ``_registry``)."""

    _registry: Any = REGISTRY

    def __post_init__(self) -> None:
        for src in self._registry:
            v = getattr(self, src.name)
            vals = _triple(src.name, v) if src.per_chain else _finite(src.name, v)
            if src.unit == "rad":
                _check_angle_error(src.name, vals if src.per_chain else (vals,))
            else:
                for x in (vals if src.per_chain else (vals,)):
                    _check_length(src.name, x, "error")
            object.__setattr__(self, src.name, vals)

    @classmethod
    def uniform(cls, value: float) -> "ErrorParams":
        """Every per-chain source of every chain equal to ``value`` (mm or rad), the robot-wide
        ones 0 (Table 2)."""
        return cls(**{name: value for name in cls._registry.per_chain_names})

    @classmethod
    def from_vector(cls, vector: ArrayLike) -> "ErrorParams":
        """Inverse of :meth:`as_vector`: the registry's ``n_params`` values in its order
        (per-chain sources, then the robot-wide ones)."""
        reg = cls._registry
        v = np.asarray(vector, dtype=float)
        if v.shape != (reg.n_params,):
            raise ParameterError(f"error vector: expected shape ({reg.n_params},), got {v.shape}")
        return cls(**{s.name: (v[reg.slice(s.name)] if s.per_chain
                               else float(v[reg.slice(s.name)][0])) for s in reg})

    def as_vector(self) -> NDArray[np.float64]:
        """All values in the registry's order: ``dr1_1..3, dr2_1..3, ..., rho_1..3, dd`` (mm/rad)."""
        return np.array([x for s in self._registry
                         for x in (getattr(self, s.name) if s.per_chain else (getattr(self, s.name),))])

    @classmethod
    def vector_names(cls) -> list[str]:
        """Names of the entries of :meth:`as_vector`, e.g. ``'da_2'`` and ``'dd'``."""
        return cls._registry.vector_names()

    def is_zero(self) -> bool:
        return not np.any(self.as_vector())

    def scaled(self, factor: float) -> "ErrorParams":
        """All errors multiplied by ``factor``."""
        return type(self).from_vector(self.as_vector() * factor)

    def __reduce__(self):
        # the source names travel with the values: a process with other plugins refuses them
        reg = self._registry
        if reg is not REGISTRY:  # a family's fixed registry (no plugins): by its class
            return (type(self), tuple(getattr(self, s.name) for s in reg))
        return (_unpickle_error_params, (reg.names, {s.name: getattr(self, s.name) for s in reg}))


def _unpickle_error_params(names: tuple[str, ...], values: dict[str, Any]) -> "ErrorParams":
    check_same_sources(names, "ErrorParams")
    return ErrorParams(**values)


def check_same_sources(names: tuple[str, ...], what: str) -> None:
    """Raise :class:`ParameterError` unless ``names`` are this process's registered sources (an
    object pickled where other plugin sources were loaded)."""
    if tuple(names) != REGISTRY.names:
        raise ParameterError(
            f"{what} was made with the error sources {list(names)}, this process has "
            f"{list(REGISTRY.names)}: load the same plugins ({PLUGINS_ENV})")


def error_params_class(registry: Any, name: str, doc: str) -> type:
    """A frozen dataclass with one field per source of ``registry`` (a per-chain source: a
    tuple of three floats, chains or towers 1-3; a robot-wide one: a float), so that a source
    is declared in one place, with the methods of :class:`ErrorParams`."""
    return make_dataclass(
        name,
        [(s.name, tuple[float, float, float] if s.per_chain else float,
          field(default=(0.0, 0.0, 0.0) if s.per_chain else 0.0)) for s in registry],
        bases=(_ErrorParamsMethods,),
        frozen=True,
        namespace={"__module__": __name__, "__doc__": doc, "_registry": registry},
    )


# One field per registered source (parameters.REGISTRY, including sources of plugins loaded
# before this module).
ErrorParams = error_params_class(REGISTRY, "ErrorParams", """Error parameters of an actual robot, in the paper's notation (mm and rad).

    One field per source of :data:`deltacomp.parameters.REGISTRY` (the paper's: ``dr1, dr2,
    da, dc, dalpha, dtheta, Re, rho`` per chain, ``dd`` for the robot). Each per-chain field is
    a tuple of three floats (chains 1, 2, 3); the constructor also accepts one number for all
    chains or any length-3 sequence. A robot-wide field is one float.
    """)


def _alpha_deg_exact(alpha: tuple[float, float, float]) -> list[float] | None:
    """Degrees that convert back to exactly these radians, or None if there are none."""
    out = []
    for rad in alpha:
        deg = math.degrees(rad)
        for cand in [round(deg, k) for k in range(6, 13)] + [deg]:
            if math.radians(cand) == rad:
                out.append(cand)
                break
        else:
            return None
    return out


class RobotFileMixin:
    """The robot-file methods every robot class shares (it provides ``to_dict`` and
    ``from_dict``; ``_FILE_HEADER`` is the comment line its files start with)."""

    _FILE_HEADER = "# deltacomp robot file: lengths in mm, angles as the key says\n"

    def to_toml_string(self) -> str:
        import tomli_w

        return self._FILE_HEADER + tomli_w.dumps(self.to_dict())  # type: ignore[attr-defined]

    def to_toml(self, path: str | Path) -> None:
        """Write the robot file (atomically: a temporary file renamed into place)."""
        from .io import atomic_write_text

        atomic_write_text(path, self.to_toml_string())

    @staticmethod
    def _file_tables(data: Any, source: str, geometry_keys: Sequence[str]):
        """``([geometry], [errors])`` of a parsed robot file, after the checks every family's
        file shares: a table at the top, known tables only, both tables tables, known
        ``[geometry]`` keys; a :class:`RobotFileError` names ``source`` and what is wrong."""
        if not isinstance(data, dict):
            raise RobotFileError(f"{source}: expected a table at top level")
        unknown = set(data) - {"robot", "geometry", "errors", "frame"}
        if unknown:
            raise RobotFileError(f"{source}: unknown table(s) {sorted(unknown)}; valid: ['errors', "
                                 "'frame', 'geometry', 'robot']")
        geom, errs = data.get("geometry", {}), data.get("errors", {})
        for tname, t in (("geometry", geom), ("errors", errs)):
            if not isinstance(t, dict):
                raise RobotFileError(f"{source}: [{tname}] must be a table, got {type(t).__name__}")
        bad = set(geom) - set(geometry_keys)
        if bad:
            raise RobotFileError(f"{source}: unknown key(s) in [geometry]: {sorted(bad)}; valid: "
                                 f"{list(geometry_keys)}")
        return geom, errs

    @classmethod
    def from_toml_string(cls, text: str, *, source: str = "<string>"):
        from .io import parse_toml

        return cls.from_dict(parse_toml(text, source), source=source)  # type: ignore[attr-defined]

    @classmethod
    def from_toml(cls, path: str | Path):
        """Read a robot file; a missing or invalid file raises :class:`RobotFileError`."""
        from .io import read_toml_text

        p = Path(path)
        return cls.from_toml_string(read_toml_text(p, "robot"), source=str(p))


def read_errors_section(params_class: type, errs: dict[str, Any]):
    """The ``[errors]`` table of a robot file as ``params_class`` (an error class of
    :func:`error_params_class`): each present key (source name + unit) one number or 3, checked
    (angle errors, lengths); a :class:`ParameterError` names ``[errors] KEY``."""
    ekw: dict[str, Any] = {}
    for src in params_class._registry:
        if src.key in errs:
            v = (_triple if src.per_chain else _finite)(f"[errors] {src.key}", errs[src.key])
            if src.unit == "rad":
                _check_angle_error(f"[errors] {src.key}", v if src.per_chain else (v,))
            else:
                for x in (v if src.per_chain else (v,)):
                    _check_length(f"[errors] {src.key}", x, "error")
            ekw[src.name] = v
    return params_class(**ekw)


@dataclass(frozen=True)
class DeltaRobot(RobotFileMixin):
    """A rotary Delta robot: nominal geometry plus error parameters (the *actual* robot).

    Parameters
    ----------
    r1, r2, a, c : float
        Fixed/moving platform circumradius, driving arm and driven arm length, mm (> 0).
    d : float
        Tool offset PN below the moving platform centre, mm (>= 0).
    alpha : sequence of 3 float
        Chain angles about Y, rad.
    errors : ErrorParams
        Errors of the actual robot; all zero for the nominal robot.
    frame : MachineFrame
        The machine frame its files' points are given in (the robot file's ``[frame]``; default
        the paper frame). The library computes in the paper frame; :meth:`to_machine` and
        :meth:`to_paper` convert.

    Examples
    --------
    >>> import deltacomp as dc
    >>> robot = dc.DeltaRobot.paper()
    >>> theta = robot.inverse([0.0, -500.0, 0.0])
    """

    r1: float = 200.0
    r2: float = 200.0
    a: float = 200.0
    c: float = 400.0
    d: float = 0.0
    alpha: tuple[float, float, float] = tuple(math.radians(x) for x in _PAPER_ALPHA_DEG)  # type: ignore[assignment]
    errors: ErrorParams = field(default_factory=ErrorParams)
    frame: MachineFrame = PAPER_FRAME

    def __post_init__(self) -> None:
        if not isinstance(self.frame, MachineFrame):
            raise ParameterError(f"frame: expected a MachineFrame, got {type(self.frame).__name__}")
        for name in ("r1", "r2", "a", "c"):
            v = _finite(name, getattr(self, name))
            if v <= 0:
                raise ParameterError(f"{name}: length must be positive, got {v}")
            _check_length(name, v)
            object.__setattr__(self, name, v)
        d = _finite("d", self.d)
        if d < 0:
            raise ParameterError(f"d: tool offset below the platform must be >= 0, got {d}")
        _check_length("d", d, "tool offset")
        object.__setattr__(self, "d", d)
        alpha = _triple("alpha", self.alpha)
        _check_chain_angles("alpha", alpha)
        object.__setattr__(self, "alpha", alpha)
        if not isinstance(self.errors, ErrorParams):
            raise ParameterError(f"errors: expected ErrorParams, got {type(self.errors).__name__}")
        # the effective quantities, as chains() builds them (each source adds to its quantity)
        ch = self._make_chains(False)
        for q, label in (("r1", "r1 + dr1"), ("r2", "r2 + dr2"), ("a", "a + da + Re"), ("c", "c + dc + rho")):
            for i, val in enumerate(getattr(ch, q).tolist()):
                if val <= 0:
                    raise ParameterError(f"chain {i + 1}: effective {label} = {val} is not positive")
                _check_length(f"chain {i + 1}: effective {label}", val)
        _check_length("effective d + dd", float(ch.D[0]), "tool offset")
        _check_chain_angles("effective alpha + dalpha", tuple(ch.alpha.tolist()), turn=False)
        self.__dict__["_chains_actual"] = ch  # the cached_property's slot: built once

    # ------------------------------------------------------------------ constructors
    @classmethod
    def paper(cls) -> "DeltaRobot":
        """The nominal robot of the paper's section 5 (r1 = r2 = a = 200, c = 400 mm, d = 0)."""
        return cls()

    @classmethod
    def paper_table2(cls) -> "DeltaRobot":
        """The paper's robot with Table 2's errors: 0.02 mm or 0.02 rad on every source, dd = 0."""
        return cls(errors=ErrorParams.uniform(0.02))

    def nominal(self) -> "DeltaRobot":
        """The same robot without errors (one cached instance per robot)."""
        return self._nominal_robot

    @cached_property
    def _nominal_robot(self) -> "DeltaRobot":
        return self if self.errors.is_zero() else replace(self, errors=ErrorParams())

    def to_machine(self, points: ArrayLike) -> NDArray[np.float64]:
        """Points ``(..., 3)`` of the paper frame in this robot's machine frame, mm."""
        return self.frame.to_machine(points)

    def to_paper(self, points: ArrayLike) -> NDArray[np.float64]:
        """Points ``(..., 3)`` of this robot's machine frame in the paper frame, mm."""
        return self.frame.to_paper(points)

    def with_errors(self, errors: ErrorParams | None = None, **sources: Any) -> "DeltaRobot":
        """A copy with other errors: a whole :class:`ErrorParams`, or some sources replaced."""
        base = self.errors if errors is None else errors
        return replace(self, errors=replace(base, **sources))

    @property
    def is_nominal(self) -> bool:
        return self.errors.is_zero()

    # ------------------------------------------------------------------ arrays for kernels
    def chains(self, *, nominal: bool = False) -> ChainArrays:
        """Effective per-chain parameters as :class:`ChainArrays` of shape (3,) (``D``: (1,)).

        Computed once per robot and cached (the arrays are read-only).
        """
        return self._chains_nominal if nominal else self._chains_actual

    def _make_chains(self, nominal: bool) -> ChainArrays:
        # each source adds to its quantity (the registry): r1 + dr1, a + da + Re, D = d + dd, ...
        q = {"r1": np.full(3, self.r1), "r2": np.full(3, self.r2), "a": np.full(3, self.a),
             "c": np.full(3, self.c), "alpha": np.asarray(self.alpha, dtype=float),
             "dtheta": np.zeros(3), "D": np.array([self.d])}
        if not nominal:
            for src in REGISTRY:
                q[src.quantity] = q[src.quantity] + np.asarray(getattr(self.errors, src.name), dtype=float)
        ch = ChainArrays(**q)
        for arr in ch:
            arr.flags.writeable = False
        return ch

    # cached_property writes the instance __dict__ directly, so the dataclass stays frozen, and
    # the generated __eq__/__hash__ only look at the fields.
    @cached_property
    def _chains_actual(self) -> ChainArrays:
        return self._make_chains(False)

    @cached_property
    def _chains_nominal(self) -> ChainArrays:
        return self._make_chains(True)

    @cached_property
    def _kernel_table(self) -> np.ndarray:
        """Flat parameter table of the compiled kernels (see ``kinematics.param_table``)."""
        return param_table(self.chains()).reshape(-1)

    #: The address of a read-only copy of :attr:`_kernel_table` (see :class:`_KernelTableAddress`)
    _kernel_table_address = _KernelTableAddress()

    def __getstate__(self) -> dict[str, Any]:
        # without the cached values (rebuilt on use): the kernel table's address means nothing
        # in another process
        state = dict(self.__dict__)
        for klass in type(self).__mro__:
            for name, value in vars(klass).items():
                if isinstance(value, cached_property):
                    state.pop(name, None)
                elif isinstance(value, _KernelTableAddress):
                    state.pop(name, None)
                    state.pop(value.PIN, None)
        return state

    @cached_property
    def _nominal_kernel_table(self) -> np.ndarray:
        """The same for the nominal robot (what a compensated command is the inverse of)."""
        return param_table(self.chains(nominal=True)).reshape(-1)

    # ------------------------------------------------------------------ kinematics
    @property
    def family(self):
        """Its :class:`~deltacomp.families.RobotFamily`: the rotary Delta."""
        return get_family("rotary")

    def solve_inverse(self, points: ArrayLike, *, branch: str = "outward"):
        """Full inverse kinematics; see :func:`deltacomp.kinematics.solve_inverse`."""
        return _kin.robot_solve_inverse(self, points, branch)

    def inverse(self, points: ArrayLike, *, branch: str = _OUTWARD, unreachable: str = _RAISE):
        """Commanded driving angles ``theta (..., 3)`` rad that put the tool at ``points`` mm.

        ``unreachable='raise'`` (default) raises :class:`~deltacomp.UnreachableError` naming the
        first unreachable indices and chains; ``'nan'`` returns NaN angles there instead;
        ``'mask'`` returns ``(theta, reachable)``, NaN angles and a boolean mask ``(...)`` (the
        reasons per chain: :meth:`solve_inverse`).
        """
        # One point, the defaults, a native float64 array of shape (3,): straight to the compiled
        # entry point (no type dispatch, no conversion). Every name here is a module global
        # bound once, the keywords are compared by identity (a caller's equal but distinct
        # string takes the general path, with the same result), the table goes by its address
        # (an array fewer to unbox), ndim and len instead of a shape tuple: 736 -> ~630 ns a
        # call (benchmarks/bench_single.py). Anything else, or an unreachable point (named by
        # the general path), takes robot_inverse.
        if (points.__class__ is _NDARRAY and points.dtype is _F64 and points.ndim == 1
                and len(points) == 3 and branch is _OUTWARD and unreachable is _RAISE):
            entry = _POINT_INVERSE.get(_scoped_backend())  # None: the NumPy path
            if entry is not None:
                out = points.copy()  # C-contiguous; the kernel replaces the point by the angles
                if not entry(self._kernel_table_address, out):
                    return out
        return _kin.robot_inverse(self, points, branch, unreachable)

    def solve_forward(self, theta: ArrayLike):
        """Full forward kinematics; see :func:`deltacomp.kinematics.solve_forward`."""
        return _kin.robot_solve_forward(self, theta)

    def forward(self, theta: ArrayLike, *, unreachable: str = "raise"):
        """Tool position ``(..., 3)`` mm of this (actual) robot for commanded ``theta (..., 3)`` rad.

        ``unreachable`` as in :meth:`inverse`: ``'raise'`` (default), ``'nan'`` or ``'mask'``
        (``(points, reachable)``).
        """
        return _kin.robot_forward(self, theta, unreachable)

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The robot file as a dict (the schema of :meth:`from_dict`)."""
        geom: dict[str, Any] = {
            "r1_mm": self.r1,
            "r2_mm": self.r2,
            "a_mm": self.a,
            "c_mm": self.c,
            "d_mm": self.d,
        }
        deg = _alpha_deg_exact(self.alpha)
        if deg is not None:
            geom["alpha_deg"] = deg
        else:
            geom["alpha_rad"] = list(self.alpha)
        errs: dict[str, Any] = {}
        for src in REGISTRY:  # the file key of every source carries its unit: da_mm, dd_mm
            v = getattr(self.errors, src.name)
            errs[src.key] = (v[0] if v[0] == v[1] == v[2] else list(v)) if src.per_chain else v
        out: dict[str, dict[str, Any]] = {"geometry": geom, "errors": errs}
        if not self.frame.is_identity:
            out["frame"] = self.frame.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "<dict>") -> "DeltaRobot":
        """Build a robot from the parsed TOML schema; errors name ``source`` and the key."""

        def fail(msg: str) -> RobotFileError:
            return RobotFileError(f"{source}: {msg}")

        fam = robot_family_name(data, source) if isinstance(data, dict) else "rotary"
        if fam != "rotary":
            raise fail(f"[robot] family = {fam!r}: load it with deltacomp.load_robot (this is "
                       "DeltaRobot, the rotary family)")
        geom, errs = cls._file_tables(data, source, _GEOMETRY_KEYS)
        frame = MachineFrame.from_dict(data.get("frame"), source=source)
        err_keys = [src.key for src in REGISTRY]
        bad = set(errs) - set(err_keys)
        if bad:
            raise fail(f"unknown key(s) in [errors]: {sorted(bad)}; valid: {err_keys}")
        kw: dict[str, Any] = {}
        try:
            for key in ("r1_mm", "r2_mm", "a_mm", "c_mm", "d_mm"):
                name = key[:-3]
                if key in geom:
                    kw[name] = _finite(f"[geometry] {key}", geom[key])
                    if name != "d" and not kw[name] > 0:
                        raise fail(f"[geometry] {key}: length must be positive, got {kw[name]}")
                    if name == "d" and kw[name] < 0:
                        raise fail(f"[geometry] {key}: tool offset below the platform must be >= 0, "
                                   f"got {kw[name]}")
                    _check_length(f"[geometry] {key}", kw[name], "tool offset" if name == "d" else "length")
                else:
                    kw[name] = _PAPER_GEOMETRY[name]
            if "alpha_deg" in geom and "alpha_rad" in geom:
                raise fail("[geometry] give alpha_deg or alpha_rad, not both")
            if "alpha_rad" in geom:
                kw["alpha"] = _triple("[geometry] alpha_rad", geom["alpha_rad"])
                _check_chain_angles("[geometry] alpha_rad", kw["alpha"])
            else:
                deg = _triple("[geometry] alpha_deg", geom.get("alpha_deg", list(_PAPER_ALPHA_DEG)))
                if not isinstance(geom.get("alpha_deg", []), list):
                    raise fail("[geometry] alpha_deg must be a list of 3 numbers")
                kw["alpha"] = tuple(math.radians(v) for v in deg)
                _check_chain_angles("[geometry] alpha_deg", kw["alpha"], "deg")
            errors = read_errors_section(ErrorParams, errs)
        except RobotFileError:
            raise
        except ParameterError as exc:
            raise fail(str(exc)) from None
        try:
            return cls(**kw, errors=errors, frame=frame)
        except ParameterError as exc:
            raise fail(str(exc)) from None



def robot_family_name(data: Any, source: str) -> str:
    """The ``[robot] family`` of a parsed robot file (``'rotary'`` when absent); a
    :class:`RobotFileError` names the key for anything but a registered family's name."""
    from .families import family_names

    sec = data.get("robot", {}) if isinstance(data, dict) else {}
    if not isinstance(sec, dict):
        raise RobotFileError(f"{source}: [robot] must be a table, got {type(sec).__name__}")
    bad = set(sec) - {"family"}
    if bad:
        raise RobotFileError(f"{source}: unknown key(s) in [robot]: {sorted(bad)}; valid: ['family']")
    fam = sec.get("family", "rotary")
    if not isinstance(fam, str) or fam not in family_names():
        raise RobotFileError(f"{source}: [robot] family: expected one of {family_names()}, got {fam!r}")
    return fam


#: Built-in rotary robots by name (every family's: :data:`deltacomp.robots.BUILTIN_ROBOTS`).
BUILTIN_ROBOTS = {
    "paper": DeltaRobot.paper,
    "paper-table2": DeltaRobot.paper_table2,
}
