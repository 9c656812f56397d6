"""Firmware interchange: a deltacomp robot as the Delta configuration of a motion firmware, read
back, what the firmware cannot hold, and the error left by the firmware's model of the actual
robot. Rotary Deltas (:class:`~deltacomp.geometry.DeltaRobot`): Klipper, LinuxCNC,
RepRapFirmware, below. Linear Deltas (:class:`~deltacomp.linear.LinearDeltaRobot`, Delta 3D
printers): Klipper, Marlin, RepRapFirmware, in :mod:`deltacomp.firmware.linear` and its format
modules; the functions here (:func:`export_config`, :func:`import_config`,
:func:`firmware_robot`, :func:`unrepresentable`, :func:`workspace_points`,
:func:`remaining_error`) take a robot of either family and dispatch on it, and
:func:`get_firmware` ``(name, family)`` has one registry per family.

Every firmware module registers one :class:`Firmware` (``name``, ``export(robot) -> text``,
``import_text(text, source) -> DeltaRobot``); the rest is shared:

* :func:`firmware_robot` -- the robot the firmware actually models (``import_text(export(robot))``),
* :func:`unrepresentable` -- the effective per-chain quantities it cannot hold, by name and value,
* :func:`remaining_error` -- the actual robot driven by the firmware's inverse: max and RMS mm.

The firmware frames (see ``docs/firmware.md``): Z up, ``(X, Y, Z) = Rz(psi) (x, -z, y) +
(0, 0, z0)`` from the paper's frame ``(x, y, z)`` (Y up), with ``psi`` the firmware's own first
arm direction and ``z0`` the bed depth below the base plane (0 for LinuxCNC, whose origin is the
plane of the hip joints). Arm angles in the firmwares are degrees; Klipper and RepRapFirmware
measure them upward from the horizontal (``-theta``), LinuxCNC downward (``theta``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..exceptions import DeltaCompError, ParameterError, RobotFileError
from ..geometry import DeltaRobot, ErrorParams

__all__ = [
    "Firmware",
    "ExportSettings",
    "Unrepresentable",
    "RemainingError",
    "FIRMWARES",
    "register_firmware",
    "get_firmware",
    "export_config",
    "import_config",
    "firmware_robot",
    "unrepresentable",
    "remaining_error",
    "workspace_points",
    "default_bed_depth",
    "robot_from_chains",
    "to_firmware_frame",
    "from_firmware_frame",
    "config_family",
    "family_of",
    "LinearExportSettings",
    "LinearFirmware",
    "LINEAR_FIRMWARES",
    "get_linear_firmware",
]

#: Differences below this (mm or rad) are rounding of the text round trip, not lost parameters.
TOLERANCE = 1e-9


@dataclass(frozen=True)
class ExportSettings:
    """What a firmware needs that a deltacomp robot does not say.

    Attributes
    ----------
    bed_depth : float or None
        Depth of the bed (the firmware's Z = 0) below the fixed-platform plane, mm (> 0);
        ``None``: :func:`default_bed_depth` (the bottom of the default workspace grid).
    home_theta : float
        Commanded driving angle (deltacomp's convention: rad, downward from the base plane) at
        which the homing switches trigger; the actual arm then stands at ``home_theta + dtheta_i``.
    r2 : float or None
        Moving-platform radius given to an imported robot, mm, when the firmware holds only
        ``r1 - r2`` (Klipper, RepRapFirmware) and the file has no deltacomp header; ``None``: the
        header's value, else the paper's 200 mm. The kinematics depend on ``r1 - r2`` only.
    """

    bed_depth: float | None = None
    home_theta: float = 0.0
    r2: float | None = None

    def __post_init__(self) -> None:
        if self.bed_depth is not None and not (math.isfinite(self.bed_depth) and self.bed_depth > 0):
            raise ParameterError(f"bed depth: expected a finite number > 0 mm, got {self.bed_depth}")
        if not (math.isfinite(self.home_theta) and abs(self.home_theta) < math.pi / 2):
            raise ParameterError(f"home theta: expected a finite angle within +-90 deg, got "
                                 f"{math.degrees(self.home_theta)} deg")
        if self.r2 is not None and not (math.isfinite(self.r2) and self.r2 > 0):
            raise ParameterError(f"r2: expected a finite number > 0 mm, got {self.r2}")


@dataclass(frozen=True)
class Unrepresentable:
    """One effective parameter the firmware cannot hold.

    Attributes
    ----------
    name : str
        The deltacomp quantity, e.g. ``'r1 - r2'`` (sources dr1, dr2), ``'alpha'``.
    chain : int or None
        Chain 1..3, or None for a robot-wide quantity (``'d'``).
    value : float
        Actual minus what the firmware holds, in ``unit``.
    unit : str
        ``'mm'`` or ``'deg'``.
    note : str
        Why the firmware cannot hold it.
    """

    name: str
    chain: int | None
    value: float
    unit: str
    note: str
    #: What ``chain`` counts: ``'chain'`` (rotary, 1..3) or ``'tower'`` (linear, shown A, B, C).
    label: str = "chain"

    def __str__(self) -> str:
        if self.chain is None:
            where = ""
        elif self.label == "tower":
            where = f" (tower {'ABC'[self.chain - 1]})"
        else:
            where = f" ({self.label} {self.chain})"
        return f"{self.name}{where}: {self.value:+.6g} {self.unit} ({self.note})"


@dataclass(frozen=True)
class RemainingError:
    """Error of the actual robot driven by the firmware's model, over a set of points.

    Attributes
    ----------
    max_mm, rms_mm : float
        Largest and root-mean-square distance between the reached and the target points, mm.
    n_points : int
        Points given.
    n_used : int
        Points both robots reach (the others are left out).
    """

    max_mm: float
    rms_mm: float
    n_points: int
    n_used: int

    def __str__(self) -> str:
        return (f"max {self.max_mm:.4g} mm, RMS {self.rms_mm:.4g} mm over {self.n_used} of "
                f"{self.n_points} workspace points")


@dataclass(frozen=True)
class Firmware:
    """A firmware's rotary-Delta configuration format.

    Attributes
    ----------
    name : str
        Registry and CLI name (``'klipper'``).
    title : str
        Human name.
    suffix : str
        Usual file ending of the configuration (``'.cfg'``).
    export : callable ``(robot, settings) -> str``
        The configuration text; the quantities it cannot hold take the values of
        :func:`firmware_robot` (shared means, nominal layout).
    import_text : callable ``(text, source, settings) -> DeltaRobot``
        The robot the configuration describes; errors name ``source``, the line and the key.
    psi_deg : float
        Direction (deg, counter-clockwise about Z seen from above) of the firmware's first arm
        in its own frame, where deltacomp's chain 1 is put.
    lowered_origin : bool
        True when the firmware's Z = 0 is the bed (Klipper, RRF), False when it is the plane of
        the shoulder joints (LinuxCNC).
    notes : dict
        Why each quantity cannot be held (keys of :func:`unrepresentable`'s names).
    """

    name: str
    title: str
    suffix: str
    export: Callable[[DeltaRobot, ExportSettings], str]
    import_text: Callable[[str, str, ExportSettings], DeltaRobot]
    psi_deg: float
    lowered_origin: bool
    notes: dict = field(default_factory=dict)


#: Firmware formats by name.
FIRMWARES: dict[str, Firmware] = {}


def register_firmware(fw: Firmware) -> Firmware:
    """Add ``fw`` to :data:`FIRMWARES` (a second firmware of the same name is refused)."""
    if fw.name in FIRMWARES and FIRMWARES[fw.name] is not fw:
        raise ParameterError(f"firmware {fw.name!r} is already registered")
    FIRMWARES[fw.name] = fw
    return fw


def get_firmware(name: str, family: str = "rotary"):
    """The registered firmware ``name`` of robot family ``family`` (``'rotary'``: a
    :class:`Firmware`; ``'linear'``: a :class:`~deltacomp.firmware.linear.LinearFirmware`); an
    unknown name lists the known ones."""
    if family == "linear":
        return get_linear_firmware(name)
    if family != "rotary":
        raise DeltaCompError(f"firmware family {family!r}: unknown; known: ['linear', 'rotary']")
    _load_builtin()
    try:
        return FIRMWARES[name]
    except KeyError:
        hint = ""
        if name in _linear_names():
            hint = f" ({name} has a linear-Delta format only: get_firmware({name!r}, 'linear'))"
        raise DeltaCompError(f"firmware {name!r}: unknown; known: {sorted(FIRMWARES)}{hint}") from None


def load_linear_formats() -> None:
    """Import the linear-Delta format modules (each registers itself)."""
    from . import linear_klipper, linear_rrf, marlin  # noqa: F401


def _linear_names() -> list[str]:
    from .linear import LINEAR_FIRMWARES

    load_linear_formats()
    return sorted(LINEAR_FIRMWARES)


def family_of(robot) -> str:
    """``'linear'`` for a :class:`~deltacomp.linear.LinearDeltaRobot`, else ``'rotary'``."""
    from ..linear import LinearDeltaRobot

    return "linear" if isinstance(robot, LinearDeltaRobot) else "rotary"


def _linear_settings(settings, name: str):
    from .linear import LinearExportSettings

    if settings is None:
        return LinearExportSettings()
    if isinstance(settings, LinearExportSettings):
        return settings
    if isinstance(settings, ExportSettings) and settings == ExportSettings():
        return LinearExportSettings()
    raise ParameterError(f"{name}: a linear robot takes LinearExportSettings (the commanded "
                         f"endstops), not {type(settings).__name__} (bed depth, homing angle, r2: "
                         f"rotary Deltas only)")


def config_family(name: str, text: str, source: str = "<string>") -> str:
    """Which family a configuration of firmware ``name`` describes: Klipper by its ``[printer]
    kinematics`` (``delta``: linear, ``rotary_delta``: rotary), RepRapFirmware by an ``M669
    K10`` line (rotary; otherwise linear: ``M665``/``M666``, ``M669 K3``), Marlin linear,
    LinuxCNC rotary."""
    if name == "marlin":
        return "linear"
    if name == "linuxcnc":
        return "rotary"
    if name == "klipper":
        from .klipper import parse_sections

        kin = parse_sections(text, source).get("printer", {}).get("kinematics")
        if kin is None:
            raise RobotFileError(f"{source}: [printer] kinematics: missing; expected delta (linear) "
                                 f"or rotary_delta")
        if kin[0] == "delta":
            return "linear"
        if kin[0] == "rotary_delta":
            return "rotary"
        raise RobotFileError(f"{source}:{kin[1]}: [printer] kinematics: {kin[0]!r} is not a delta; "
                             f"expected delta (linear) or rotary_delta")
    if name == "rrf":
        for raw in text.splitlines():
            words = raw.split(";", 1)[0].upper().split()
            if words and words[0] == "M669" and "K10" in words[1:]:
                return "rotary"
        return "linear"
    get_firmware(name)  # an unknown name: the error lists the known ones
    return "rotary"


def _load_builtin() -> None:
    from . import klipper, linuxcnc, rrf  # noqa: F401  (each registers itself)


# --------------------------------------------------------------------------- frames
def to_firmware_frame(points: ArrayLike, psi_deg: float, z0: float) -> NDArray[np.float64]:
    """Points ``(..., 3)`` mm of the paper's frame (Y up) in a firmware frame (Z up): ``(X, Y, Z)
    = Rz(psi) (x, -z, y) + (0, 0, z0)``; chain i's arm then points at ``psi + alpha_i``."""
    p = np.asarray(points, dtype=float)
    c, s = math.cos(math.radians(psi_deg)), math.sin(math.radians(psi_deg))
    u, v = p[..., 0], -p[..., 2]
    return np.stack([c * u - s * v, s * u + c * v, p[..., 1] + z0], axis=-1)


def from_firmware_frame(points: ArrayLike, psi_deg: float, z0: float) -> NDArray[np.float64]:
    """The inverse of :func:`to_firmware_frame`."""
    q = np.asarray(points, dtype=float)
    c, s = math.cos(math.radians(psi_deg)), math.sin(math.radians(psi_deg))
    u = c * q[..., 0] + s * q[..., 1]
    v = -s * q[..., 0] + c * q[..., 1]
    return np.stack([u, q[..., 2] - z0, -v], axis=-1)


# --------------------------------------------------------------------------- workspace
def _grid_heights(robot: DeltaRobot) -> tuple[float, float]:
    """Tool heights y (mm) at the centre with all arms at 20 and 60 deg below the base plane
    (the nominal robot): the default grid's top and bottom."""
    nom = robot.nominal()
    top = nom.forward(np.radians([20.0, 20.0, 20.0]))[1]
    bottom = nom.forward(np.radians([60.0, 60.0, 60.0]))[1]
    return float(top), float(bottom)


def default_bed_depth(robot: DeltaRobot) -> float:
    """Depth (mm) below the base plane of the default workspace grid's bottom: where the
    firmware's Z = 0 (the bed) is put unless told otherwise."""
    return -_grid_heights(robot)[1]


def workspace_points(robot: DeltaRobot, *, n_levels: int = 7, n_rings: int = 5,
                     n_around: int = 24) -> NDArray[np.float64]:
    """A cylinder of points ``(N, 3)`` mm in the paper's frame: ``n_levels`` heights between
    the tool heights at the centre for arms at 20 and 60 deg (nominal robot), each a disc of
    radius ``(a + c) / 4`` (150 mm for the paper's robot) with ``n_rings`` rings of
    ``n_around`` points around the centre. ``N = n_levels (1 + n_rings n_around)``. For a
    linear robot: :func:`deltacomp.firmware.linear.linear_workspace_points` (internal frame)."""
    if family_of(robot) == "linear":
        from .linear import linear_workspace_points

        return linear_workspace_points(robot, n_levels=n_levels, n_rings=n_rings, n_around=n_around)
    top, bottom = _grid_heights(robot)
    radius = 0.25 * (robot.a + robot.c)
    rings = np.linspace(0.0, radius, n_rings + 1)[1:]
    phi = np.linspace(0.0, 2 * math.pi, n_around, endpoint=False)
    rr = np.concatenate([[0.0], np.repeat(rings, n_around)])
    pp = np.concatenate([[0.0], np.tile(phi, n_rings)])
    disc = np.stack([rr * np.cos(pp), rr * np.sin(pp)], axis=-1)  # (M, 2): x, z
    ys = np.linspace(top, bottom, n_levels)
    out = np.empty((n_levels, disc.shape[0], 3))
    out[..., 0] = disc[:, 0]
    out[..., 1] = ys[:, None]
    out[..., 2] = disc[:, 1]
    return out.reshape(-1, 3)


# --------------------------------------------------------------------------- robots
def robot_from_chains(*, r1: float, r2: float, a: ArrayLike, c: ArrayLike, alpha: ArrayLike,
                      dtheta: ArrayLike, d: float, source: str) -> DeltaRobot:
    """A robot with the given effective per-chain quantities: the nominal geometry takes chain
    1's ``a``, ``c`` and the exact ``alpha``; the other chains' lengths and the angle offsets
    are errors (``da``, ``dc``, ``dtheta``). Lengths mm, angles rad; a value deltacomp refuses
    raises :class:`RobotFileError` naming ``source``."""
    a = np.asarray(a, dtype=float)
    c = np.asarray(c, dtype=float)
    errors = dict(da=tuple((a - a[0]).tolist()), dc=tuple((c - c[0]).tolist()),
                  dtheta=tuple(np.asarray(dtheta, dtype=float).tolist()))
    try:
        return DeltaRobot(r1=r1, r2=r2, a=float(a[0]), c=float(c[0]), d=d,
                          alpha=tuple(float(v) for v in np.asarray(alpha, dtype=float)),
                          errors=ErrorParams(**errors))
    except ParameterError as exc:
        raise RobotFileError(f"{source}: the configuration is not a deltacomp robot: {exc}") from None


def bed_depth_of(robot: DeltaRobot, settings: ExportSettings) -> float:
    return default_bed_depth(robot) if settings.bed_depth is None else float(settings.bed_depth)


def export_config(name: str, robot, settings=None) -> str:
    """The configuration text of firmware ``name`` for ``robot`` (its units, keys and frame):
    the rotary-Delta format for a :class:`DeltaRobot`, the linear-Delta one for a
    :class:`~deltacomp.linear.LinearDeltaRobot` (settings: :class:`ExportSettings`,
    :class:`~deltacomp.firmware.linear.LinearExportSettings`)."""
    if family_of(robot) == "linear":
        from .linear import firmware_geometry

        fw = get_firmware(name, "linear")
        return fw.export(firmware_geometry(robot, _linear_settings(settings, name),
                                           single_radius=fw.single_radius))
    return get_firmware(name).export(robot, settings or ExportSettings())


def import_config(name: str, text: str, source: str = "<string>",
                  settings: ExportSettings | None = None, *, family: str | None = None):
    """The robot a configuration text of firmware ``name`` describes; errors name ``source``,
    the line and the key. ``family``: ``'rotary'`` or ``'linear'``; None: the file's
    (:func:`config_family`). ``settings`` apply to rotary configurations only."""
    family = family or config_family(name, text, source)
    if family == "linear":
        from .linear import robot_from_geometry

        return robot_from_geometry(get_firmware(name, "linear").import_text(text, source), source)
    return get_firmware(name).import_text(text, source, settings or ExportSettings())


def firmware_robot(name: str, robot, settings=None):
    """The robot firmware ``name`` models when configured with ``export(robot)``: the exported
    text read back (what the firmware cannot hold takes its shared or nominal value)."""
    if family_of(robot) == "linear":
        from .linear import linear_firmware_robot

        return linear_firmware_robot(name, robot, _linear_settings(settings, name))
    fw = get_firmware(name)
    settings = settings or ExportSettings()
    text = fw.export(robot, settings)
    return fw.import_text(text, f"<{name} export>", settings)


def _wrap(angle: NDArray) -> NDArray:
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


def unrepresentable(name: str, robot: DeltaRobot,
                    settings: ExportSettings | None = None) -> list[Unrepresentable]:
    """The effective quantities of ``robot`` that firmware ``name`` cannot hold: each
    ``(r1 - r2)_i``, ``a_i``, ``c_i``, ``alpha_i``, ``dtheta_i`` and ``d`` (the tool offset)
    whose value in :func:`firmware_robot` differs by more than 1e-9 mm or rad, with that
    difference (actual minus firmware) in mm or deg. For a linear robot:
    :func:`deltacomp.firmware.linear.linear_unrepresentable`."""
    if family_of(robot) == "linear":
        from .linear import linear_unrepresentable

        return linear_unrepresentable(name, robot, _linear_settings(settings, name))
    fw = get_firmware(name)
    got = firmware_robot(name, robot, settings).chains()
    want = robot.chains()
    out: list[Unrepresentable] = []
    rows = [
        ("r1 - r2", want.r1 - want.r2 - (got.r1 - got.r2), "mm"),
        ("a", want.a - got.a, "mm"),
        ("c", want.c - got.c, "mm"),
        ("alpha", _wrap(want.alpha - got.alpha), "deg"),
        ("dtheta", want.dtheta - got.dtheta, "deg"),
    ]
    for qname, diff, unit in rows:
        for i, v in enumerate(np.asarray(diff, dtype=float).tolist()):
            if abs(v) > TOLERANCE:
                out.append(Unrepresentable(qname, i + 1, math.degrees(v) if unit == "deg" else v,
                                           unit, fw.notes.get(qname, "not held")))
    dd = float(want.D[0] - got.D[0])
    if abs(dd) > TOLERANCE:
        out.append(Unrepresentable("d", None, dd, "mm", fw.notes.get("d", "not held")))
    return out


def remaining_error(actual: DeltaRobot, firmware_model: DeltaRobot, points: ArrayLike) -> RemainingError:
    """Distance between where ``actual`` goes when driven by ``firmware_model``'s inverse
    (``actual.forward(firmware_model.inverse(p))``) and the target ``p``, over ``points``
    ``(..., 3)`` mm; points either robot cannot reach are left out (counted in ``n_used``)."""
    p = np.asarray(points, dtype=float)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise DeltaCompError(f"points: expected shape (..., 3), got {p.shape}")
    p = p.reshape(-1, 3)
    theta, ok1 = firmware_model.inverse(p, unreachable="mask")
    reached, ok2 = actual.forward(np.where(ok1[:, None], theta, 0.0), unreachable="mask")
    ok = ok1 & ok2
    if not ok.any():
        raise DeltaCompError("remaining error: no point of the grid is reachable by both robots")
    err = np.linalg.norm(reached[ok] - p[ok], axis=-1)
    return RemainingError(max_mm=float(err.max()), rms_mm=float(np.sqrt(np.mean(err**2))),
                          n_points=int(p.shape[0]), n_used=int(ok.sum()))


# --------------------------------------------------------------------------- text helpers
HEADER_KEY = "deltacomp:"
_HEADER_RE = re.compile(r"^\s*[#;]\s*deltacomp:\s*(.*)$")


def header_line(comment: str, robot: DeltaRobot, settings: ExportSettings, bed_depth: float | None) -> str:
    """The comment line that lets the import restore what the firmware does not hold for
    itself: the bed depth, the homing angle and r2."""
    items = [f"home_theta_deg={fmt_deg(math.degrees(settings.home_theta))}", f"r2_mm={fmt(robot.r2)}"]
    if bed_depth is not None:
        items.insert(0, f"bed_depth_mm={fmt(bed_depth)}")
    return f"{comment} {HEADER_KEY} " + " ".join(items)


def read_header(lines: list[str], settings: ExportSettings, source: str) -> ExportSettings:
    """``settings`` completed by a deltacomp header line, when the file has one: the header's
    bed depth and r2 where ``settings`` has None, and its homing angle."""
    for n, line in enumerate(lines, 1):
        m = _HEADER_RE.match(line)
        if not m:
            continue
        kw = {}
        for item in m.group(1).split():
            k, _, v = item.partition("=")
            try:
                x = float(v)
            except ValueError:
                raise RobotFileError(f"{source}:{n}: deltacomp header {item!r}: expected key=number") from None
            if k == "bed_depth_mm":
                kw["bed_depth"] = x
            elif k == "home_theta_deg":
                kw["home_theta"] = math.radians(x)
            elif k == "r2_mm":
                kw["r2"] = x
            else:
                raise RobotFileError(f"{source}:{n}: deltacomp header: unknown key {k!r}; valid: "
                                     f"bed_depth_mm, home_theta_deg, r2_mm")
        try:
            # the caller's bed depth and r2 win when given; the homing angle is the header's
            # (the file was exported with it)
            return ExportSettings(
                bed_depth=settings.bed_depth if settings.bed_depth is not None else kw.get("bed_depth"),
                home_theta=kw.get("home_theta", settings.home_theta),
                r2=settings.r2 if settings.r2 is not None else kw.get("r2"))
        except ParameterError as exc:
            raise RobotFileError(f"{source}:{n}: deltacomp header: {exc}") from None
    return settings


#: Decimals kept in a firmware configuration: 1e-12 mm / 1e-12 deg (5e-13 of rounding, far below
#: any tolerance here and below the tests' 1e-9 mm agreement), so that 249.8 - 250.2 prints as
#: -0.4, not the -0.39999999999997726 of the subtraction's rounding (a user reads these lines).
FIRMWARE_DECIMALS = 12


def fmt_deg(x: float) -> str:
    """An angle in degrees, rounded to :data:`FIRMWARE_DECIMALS` decimals (120 deg from radians
    prints as 120, not 120.00000000000001)."""
    return fmt(x)


def fmt(x: float) -> str:
    """A number rounded to :data:`FIRMWARE_DECIMALS` decimals and written with the shortest digits
    that read back as that float, without an exponent (RepRapFirmware's G-code parser reads 'e' as
    a parameter letter)."""
    v = round(float(x), FIRMWARE_DECIMALS) + 0.0  # + 0.0: no "-0"
    return np.format_float_positional(v, unique=True, trim="-")


# the linear-Delta formats (deltacomp.firmware.linear and its format modules)
from .linear import (LINEAR_FIRMWARES, LinearExportSettings, LinearFirmware,  # noqa: E402
                     get_linear_firmware)
