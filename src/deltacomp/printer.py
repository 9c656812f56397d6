"""The printer job (issue 13, item 4): from the probe output a Delta 3D printer's firmware prints
to a calibrated robot, what the probe points can identify, the firmware's new configuration and
the bed's height error before and after.

The chain, for a linear Delta whose firmware kinematics are ``controller``
(:class:`~deltacomp.linear.LinearDeltaRobot`, from the firmware's configuration or a robot file):

1. :func:`parse_probe_text` reads the firmware's console lines (Klipper ``probe at X,Y is z=Z``,
   Marlin ``Bed X: .. Y: .. Z: ..``, RepRapFirmware ``Stopped at height Z mm`` after the command
   that put the head there, or ``Bed equation fits points [x, y, z] ...``; or a plain CSV
   ``x_mm,y_mm,z_mm``) into :class:`ProbeReadings`: the commanded nozzle position at each trigger,
   in the printer frame (Z up, origin at the bed centre), with each row's line number.
2. The controller's inverse kinematics turn those positions into the carriage positions it
   commanded (the firmware's Cartesian form of the probe measurement kind).
3. :func:`deltacomp.calibration.calibrate` fits the actual robot and the bed plane to the
   contacts (the probe measurement kind; its SVD says what the points can and cannot identify).
4. The firmware's new model: the fitted robot mapped onto what the firmware holds
   (:func:`deltacomp.firmware.linear.firmware_geometry`), then those held parameters adjusted so
   that the fitted robot's nozzle follows the fitted bed when the firmware commands ``z = 0``
   (:func:`conform_geometry`: what the firmware cannot hold, such as tower tilts, is traded for
   what it can, for the first layer).
5. The bed's height error (the nozzle's height above the bed where the firmware commands
   ``z = 0``, mm) on a grid over the probed disc, before (the current configuration) and after
   (the new one), both on the fitted robot: :class:`HeightMap`.

Conventions of the probe offsets (``ProbeOffset``), as each firmware holds them:

* Klipper ``[probe] x_offset, y_offset, z_offset``: the printed X, Y, Z are the nozzle's position
  at the trigger; the nozzle is ``z_offset`` above the bed then.
* Marlin ``M851 X Y Z``: the printed X, Y are the probe's (the nozzle's plus the offset), Z the
  bed height (the nozzle's Z at the trigger plus ``M851 Z``, negative for a probe below the
  nozzle).
* RepRapFirmware ``G31 X Y Z``: ``Stopped at height`` is the nozzle's Z at the trigger (G31 Z:
  its height above the bed then); the X, Y come from the last ``G0``/``G1`` (the head's, i.e. the
  nozzle's position) or ``G30 ... X Y`` (the probe's) line before it; ``Bed equation fits points``
  and a ``heightmap.csv`` (``G29``) give the probe's X, Y and the bed height.
* CSV ``x_mm,y_mm,z_mm``: the nozzle's position at the trigger (Klipper's convention).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .exceptions import DeltaCompError, InputFileError, ParameterError

__all__ = [
    "PROBE_FORMATS",
    "FIRMWARE_FORMATS",
    "ProbeOffset",
    "ProbeReadings",
    "parse_probe_text",
    "read_probe_file",
    "BedPlane",
    "HeightMap",
    "PrinterJobResult",
    "height_error",
    "bed_grid",
    "robot_in_bed_frame",
    "bed_frame_residual_mm",
    "kinematics_words",
    "suspect_trigger",
    "conform_geometry",
    "run_printer_job",
    "simulate_probe_triggers",
    "format_probe_output",
    "plot_height_maps",
    "wrap_prose",
]

#: The console formats :func:`parse_probe_text` reads (``csv``: a plain ``x_mm,y_mm,z_mm`` file).
PROBE_FORMATS = ("klipper", "marlin", "rrf", "csv")
#: The firmwares of the printer job (linear-Delta formats of :mod:`deltacomp.firmware`).
FIRMWARE_FORMATS = ("klipper", "marlin", "rrf")

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_TOKEN = r"[^\s,\]\[]+"  # a cell as printed; checked as a number afterwards (names the line if bad)
_KLIPPER = re.compile(rf"probe at\s+({_TOKEN})\s*,\s*({_TOKEN})\s+is\s+z\s*=\s*({_TOKEN})", re.I)
_KLIPPER_MARK = re.compile(r"\bprobe at\b", re.I)
_MARLIN = re.compile(rf"Bed\s+X:\s*({_TOKEN})\s+Y:\s*({_TOKEN})\s+Z:\s*({_TOKEN})", re.I)
_MARLIN_MARK = re.compile(r"\bBed\s+X\s*:", re.I)
_RRF_STOP = re.compile(rf"Stopped at height\s+({_TOKEN})\s*mm", re.I)
_RRF_STOP_MARK = re.compile(r"\bStopped at height\b", re.I)
_RRF_EQ_MARK = re.compile(r"Bed equation fits points", re.I)
_RRF_TRIPLE = re.compile(rf"\[\s*({_TOKEN})\s*,\s*({_TOKEN})\s*,\s*({_TOKEN})\s*\]")
_GCODE_MOVE = re.compile(r"^\s*(?:N\d+\s+)?(G0|G00|G1|G01|G30)(?=\s|$|;)(.*)$", re.I)
_MAX_LISTED = 5


#: The width the printer summary's prose is wrapped at (columns).
SUMMARY_WIDTH = 100


def wrap_prose(line: str, width: int = SUMMARY_WIDTH) -> list[str]:
    """``line`` wrapped at ``width`` columns between words (never inside a word, a number or a
    hyphenated name), its continuation lines indented two spaces beyond its own indent."""
    import textwrap

    indent = line[: len(line) - len(line.lstrip(" "))]
    return textwrap.wrap(line, width, subsequent_indent=indent + "  ", break_long_words=False,
                         break_on_hyphens=False) or [line]


# --------------------------------------------------------------------------- probe output
@dataclass(frozen=True)
class ProbeOffset:
    """The probe's offset from the nozzle, mm, as the firmware holds it (Klipper ``[probe]
    x_offset, y_offset, z_offset``; Marlin ``M851 X Y Z``; RepRapFirmware ``G31 X Y Z``; see the
    module's text for what each firmware prints with it)."""

    x_mm: float = 0.0
    y_mm: float = 0.0
    z_mm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_mm", "y_mm", "z_mm"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ParameterError(f"probe offset {name}: expected a finite number of mm, got {v}")
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class ProbeReadings:
    """Probe triggers read from a firmware's output.

    Attributes
    ----------
    source : str
        The file (or ``<string>``) they came from.
    format : str
        One of :data:`PROBE_FORMATS`.
    printed_mm : ndarray, (n, 3)
        X, Y, Z as the firmware printed them.
    lines : tuple of int
        The 1-based line of each trigger in ``source``.
    nozzle_mm : ndarray, (n, 3)
        The commanded nozzle position at each trigger, printer frame (Z up), mm.
    trigger_height_mm : float
        The nozzle's height above the bed when the probe triggers (the offsets' Z in the
        firmware's convention).
    probe_xy_mm : tuple of 2 float
        Where the probe touches, relative to the nozzle, mm.
    """

    source: str
    format: str
    printed_mm: NDArray[np.float64]
    lines: tuple[int, ...]
    nozzle_mm: NDArray[np.float64]
    trigger_height_mm: float = 0.0
    probe_xy_mm: tuple[float, float] = (0.0, 0.0)

    def __len__(self) -> int:
        return len(self.lines)

    def labels(self) -> list[str]:
        """``'FILE: line L'`` of every trigger (the calibration names rows with them)."""
        return [f"{self.source}: line {n}" for n in self.lines]

    @property
    def bed_height_mm(self) -> NDArray[np.float64]:
        """The bed height the current configuration sees at each trigger (nozzle Z minus the
        trigger height), ``(n,)`` mm: 0 everywhere on a calibrated printer with a flat bed."""
        return self.nozzle_mm[:, 2] - self.trigger_height_mm


def _number(cell: str, source: str, line: int, what: str, raw: str) -> float:
    try:
        v = float(cell)
    except ValueError:
        raise InputFileError(f"{source}: line {line}: {what}: {cell!r} is not a number in "
                             f"{raw.strip()[:120]!r}") from None
    if not math.isfinite(v):
        raise InputFileError(f"{source}: line {line}: {what}: {cell!r} is not a finite number")
    return v


def _bad_line(source: str, line: int, raw: str, expected: str) -> InputFileError:
    return InputFileError(f"{source}: line {line}: cannot read {raw.strip()[:120]!r}; expected {expected}")


def _parse_marked(lines: list[str], source: str, mark, pattern, expected: str, axes: str):
    """``(line, [x, y, z])`` of every line ``mark`` finds; such a line that ``pattern`` (three
    number groups) does not read is refused, naming ``expected``."""
    out = []
    for n, raw in enumerate(lines, 1):
        if not mark.search(raw):
            continue
        m = pattern.search(raw)
        if not m:
            raise _bad_line(source, n, raw, expected)
        out.append((n, [_number(m.group(k + 1), source, n, a, raw) for k, a in enumerate(axes)]))
    return out


def _parse_klipper(lines: list[str], source: str):
    return _parse_marked(lines, source, _KLIPPER_MARK, _KLIPPER, "Klipper's 'probe at X,Y is z=Z'", "xyz")


def _parse_marlin(lines: list[str], source: str):
    return _parse_marked(lines, source, _MARLIN_MARK, _MARLIN, "Marlin's 'Bed X: x Y: y Z: z'", "XYZ")


def _parse_rrf(lines: list[str], source: str, offset: ProbeOffset):
    """RRF rows as ``(line, [nozzle x, nozzle y, nozzle z])``."""
    out = []
    head: tuple[float, float] | None = None  # the nozzle's X, Y from the move lines seen so far
    hx = hy = None
    for n, raw in enumerate(lines, 1):
        code = raw.split(";", 1)[0]
        g = _GCODE_MOVE.match(code)
        if g:
            words = dict((w[0].upper(), w[1:]) for w in g.group(2).split() if len(w) > 1)
            cmd = g.group(1).upper()
            x = _number(words["X"], source, n, "X", raw) if "X" in words else None
            y = _number(words["Y"], source, n, "Y", raw) if "Y" in words else None
            if cmd == "G30":  # the probe's position: the head goes to it less the offset
                x = None if x is None else x - offset.x_mm
                y = None if y is None else y - offset.y_mm
            hx = x if x is not None else hx
            hy = y if y is not None else hy
            head = (hx, hy) if hx is not None and hy is not None else None
            continue
        if _RRF_EQ_MARK.search(raw):
            rest = raw[_RRF_EQ_MARK.search(raw).end():]
            triples = _RRF_TRIPLE.findall(rest)
            leftover = _RRF_TRIPLE.sub("", rest).strip()
            if not triples or leftover:
                raise _bad_line(source, n, raw, "'Bed equation fits points [x, y, z] [x, y, z] ...'")
            for t in triples:
                x, y, z = (_number(c, source, n, a, raw) for c, a in zip(t, "xyz"))
                out.append((n, [x - offset.x_mm, y - offset.y_mm, z + offset.z_mm]))
            continue
        if _RRF_STOP_MARK.search(raw):
            m = _RRF_STOP.search(raw)
            if not m:
                raise _bad_line(source, n, raw, "RepRapFirmware's 'Stopped at height Z mm'")
            if head is None:
                raise InputFileError(
                    f"{source}: line {n}: 'Stopped at height' without the probe's X and Y: put the "
                    "command that moved the head there (G1 X.. Y.., or G30 P.. X.. Y.. S-1) on a line "
                    "before it")
            out.append((n, [head[0], head[1], _number(m.group(1), source, n, "height", raw)]))
    return out


_HEIGHTMAP_MARK = "RepRapFirmware height map file"
_HEIGHTMAP_COLUMNS = (("xmin", "xmax", "ymin", "ymax", "radius", "xspacing", "yspacing", "xnum", "ynum"),
                      ("axis0", "axis1", "min0", "max0", "min1", "max1", "radius", "spacing0", "spacing1",
                       "num0", "num1"))


def _is_heightmap(lines: list[str]) -> bool:
    first = next((ln for ln in lines if ln.strip()), "")
    return first.lstrip().startswith(_HEIGHTMAP_MARK)


def _parse_heightmap(lines: list[str], source: str, offset: ProbeOffset):
    """RepRapFirmware's ``heightmap.csv`` (G29; ``Grid.cpp``): a header line, the column names
    (``xmin,xmax,...`` in v2 files of RRF 2, ``axis0,axis1,min0,...`` in RRF 3), their values,
    then one line per Y from the lowest, cells ``%7.3f``, and a bare ``0`` (no decimal point) where
    no point was probed. The cells are the bed height at the probe's X, Y."""
    body = [(n, ln) for n, ln in enumerate(lines, 1) if ln.strip()]
    if len(body) < 3:
        raise InputFileError(f"{source}: a RepRapFirmware height map needs its header, column and "
                             "grid lines; the file ends early")
    (nc, cols_line), (nv, vals_line) = body[1], body[2]
    cols = tuple(c.strip() for c in cols_line.split(","))
    vals = [c.strip() for c in vals_line.split(",")]
    if cols not in _HEIGHTMAP_COLUMNS:
        raise InputFileError(f"{source}: line {nc}: expected the height map's columns "
                             f"{','.join(_HEIGHTMAP_COLUMNS[1])} (or the older {','.join(_HEIGHTMAP_COLUMNS[0])}), "
                             f"got {cols_line.strip()[:120]!r}")
    if len(vals) != len(cols):
        raise InputFileError(f"{source}: line {nv}: {len(vals)} values for {len(cols)} columns")
    grid = dict(zip(cols, vals))
    if cols == _HEIGHTMAP_COLUMNS[1]:
        if (grid["axis0"].upper(), grid["axis1"].upper()) != ("X", "Y"):
            raise InputFileError(f"{source}: line {nv}: a height map over axes {grid['axis0']}, "
                                 f"{grid['axis1']}; expected X, Y")
        keys = ("min0", "min1", "spacing0", "spacing1", "num0", "num1")
    else:
        keys = ("xmin", "ymin", "xspacing", "yspacing", "xnum", "ynum")
    x0, y0, dx, dy, nx, ny = (_number(grid[k], source, nv, k, vals_line) for k in keys)
    if not (nx >= 1 and ny >= 1 and float(nx).is_integer() and float(ny).is_integer()):
        raise InputFileError(f"{source}: line {nv}: the point counts must be whole numbers >= 1, got "
                             f"{nx:g}, {ny:g}")
    rows = body[3:]
    if len(rows) != int(ny):
        raise InputFileError(f"{source}: the height map says {int(ny)} rows of points, the file has "
                             f"{len(rows)} (from line {rows[0][0] if rows else nv + 1})")
    out = []
    for j, (n, raw) in enumerate(rows):
        cells = [c.strip() for c in raw.split(",")]
        if len(cells) != int(nx):
            raise InputFileError(f"{source}: line {n}: {len(cells)} heights, the height map says {int(nx)} per row")
        for i, c in enumerate(cells):
            if c == "0":  # RRF's mark of a point not probed (a probed zero is written 0.000)
                continue
            z = _number(c, source, n, f"height {i + 1}", raw)
            out.append((n, [x0 + i * dx - offset.x_mm, y0 + j * dy - offset.y_mm, z + offset.z_mm]))
    return out


def _parse_csv(text: str, source: str):
    import io as _io
    import csv

    from .io import CsvTable

    rows, lines, header = [], [], None
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cells = next(csv.reader(_io.StringIO(s)))
        if header is None:
            header = [c.strip() for c in cells]
            continue
        if len(cells) != len(header):
            raise InputFileError(f"{source}: line {n}: {len(cells)} cells, the header has {len(header)}")
        rows.append(cells)
        lines.append(n)
    table = CsvTable(source=source, columns=header or [], rows=rows, lines=lines)
    table.require(["x_mm", "y_mm", "z_mm"])
    vals = table.floats(["x_mm", "y_mm", "z_mm"])
    return [(n, list(v)) for n, v in zip(lines, vals)]


def _is_csv(text: str) -> bool:
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cols = [c.strip() for c in s.split(",")]
        return {"x_mm", "y_mm", "z_mm"} <= set(cols)
    return False


def parse_probe_text(text: str, firmware: str, source: str = "<string>",
                     offset: ProbeOffset | None = None) -> ProbeReadings:
    """The probe triggers of a firmware's console output (or a CSV ``x_mm,y_mm,z_mm``).

    Parameters
    ----------
    text : str
        What the user copied from the console (other lines, and lines starting with ``#``, are
        ignored) or a CSV file.
    firmware : str
        ``'klipper'``, ``'marlin'`` or ``'rrf'``: the format of the console lines (a text whose
        first line is a header with ``x_mm,y_mm,z_mm`` is read as CSV whatever the firmware).
    source : str
        Named in errors (with the line).
    offset : ProbeOffset, optional
        The probe's offsets as the firmware holds them (default 0).

    Returns
    -------
    ProbeReadings

    Raises
    ------
    InputFileError
        A line that looks like a probe line but does not parse (naming its line), a non-finite
        number, no probe line at all.
    """
    if firmware not in FIRMWARE_FORMATS:
        raise ParameterError(f"firmware {firmware!r}: expected one of {', '.join(FIRMWARE_FORMATS)}")
    off = offset or ProbeOffset()
    if _is_csv(text):
        fmt, rows = "csv", _parse_csv(text, source)
        conv = lambda p: p  # noqa: E731  (nozzle positions as written)
        c = off.z_mm
    else:
        # a line starting with '#' is a note of the user's (no firmware's output starts so)
        lines = ["" if ln.lstrip().startswith("#") else ln for ln in text.splitlines()]
        fmt = firmware
        if firmware == "klipper":
            rows, c = _parse_klipper(lines, source), off.z_mm
            conv = lambda p: p  # noqa: E731
        elif firmware == "marlin":
            rows, c = _parse_marlin(lines, source), -off.z_mm
            conv = lambda p: [p[0] - off.x_mm, p[1] - off.y_mm, p[2] - off.z_mm]  # noqa: E731
        else:
            parse = _parse_heightmap if _is_heightmap(lines) else _parse_rrf
            rows, c = parse(lines, source, off), off.z_mm
            conv = lambda p: p  # noqa: E731  (already the nozzle's)
    if not rows:
        what = {"klipper": "'probe at X,Y is z=Z' (PROBE, DELTA_CALIBRATE, BED_MESH_CALIBRATE)",
                "marlin": "'Bed X: x Y: y Z: z' (G30, G29 V3)",
                "rrf": "'Stopped at height Z mm' (G30 S-1) or 'Bed equation fits points', or a "
                       "heightmap.csv (G29)"}[firmware]
        raise InputFileError(f"{source}: no probe result found; expected lines with {what}, or a CSV "
                             "with the columns x_mm,y_mm,z_mm")
    printed = np.array([r[1] for r in rows], dtype=float).reshape(-1, 3)
    nozzle = np.array([conv(r[1]) for r in rows], dtype=float).reshape(-1, 3)
    return ProbeReadings(source=source, format=fmt, printed_mm=printed,
                         lines=tuple(int(r[0]) for r in rows), nozzle_mm=nozzle,
                         trigger_height_mm=float(c), probe_xy_mm=(off.x_mm, off.y_mm))


def read_probe_file(path: str | Path, firmware: str, offset: ProbeOffset | None = None) -> ProbeReadings:
    """:func:`parse_probe_text` of a file (bounded, strict reading: a missing, binary or huge
    file is refused naming it)."""
    from .io._read import read_text_file

    text = read_text_file(path, InputFileError, "probe output")
    return parse_probe_text(text, firmware, str(path), offset)


# --------------------------------------------------------------------------- simulation
def _low(robot, z_min: float):
    """``robot`` with its bed limit at most ``z_min`` (a probe triggers below the firmware's
    z = 0 where the bed is low; the firmware probes there, below its printing limit)."""
    return robot if robot.min_z <= z_min else replace(robot, min_z=float(z_min))


def simulate_probe_triggers(actual, firmware_model, xy: ArrayLike, *, bed: tuple[float, float, float] = (0.0, 0.0, 0.0),
                            trigger_height_mm: float = 0.0, probe_xy_mm: tuple[float, float] = (0.0, 0.0),
                            noise_mm: float = 0.0, rng: np.random.Generator | int | None = None,
                            ) -> NDArray[np.float64]:
    """The commanded nozzle positions ``(n, 3)`` mm (printer frame) at which a probe triggers:
    the firmware (kinematics ``firmware_model``) lowers the nozzle at ``xy (n, 2)`` until the
    ``actual`` robot's probe, ``probe_xy_mm`` beside the nozzle and ``trigger_height_mm`` below
    it, touches the bed ``z = h + ax x + ay y`` (``bed = (h, ax, ay)``, mm and mm/mm), with a
    trigger error normal of ``noise_mm``."""
    rng = np.random.default_rng(rng)
    p = np.asarray(xy, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ParameterError(f"xy: expected shape (n, 2), got {p.shape}")
    h, ax, ay = (float(v) for v in bed)
    noise = rng.normal(0.0, noise_mm, len(p)) if noise_mm > 0 else np.zeros(len(p))
    fw = _low(firmware_model, -100.0)
    act = _low(actual, -100.0)
    z = np.full(len(p), h + trigger_height_mm)
    for _ in range(30):  # the nozzle's height moves ~1:1 with the commanded z: a fixed point
        q = np.column_stack([p, z])
        n = act.to_machine(act.forward(fw.inverse(fw.to_paper(q))))
        target = h + ax * (n[:, 0] + probe_xy_mm[0]) + ay * (n[:, 1] + probe_xy_mm[1]) + trigger_height_mm + noise
        g = n[:, 2] - target
        z = z - g
        if np.max(np.abs(g)) < 1e-12:
            break
    return np.column_stack([p, z])


def format_probe_output(nozzle_mm: ArrayLike, firmware: str, offset: ProbeOffset | None = None) -> str:
    """The console lines a firmware prints for triggers at the commanded nozzle positions
    ``(n, 3)`` mm: Klipper ``// probe at %.3f,%.3f is z=%.6f`` (``klippy/extras/probe.py``),
    Marlin ``Bed X: %.3f Y: %.3f Z: %.3f`` (``G29 V3`` / ``probe_at_point``), RepRapFirmware a
    ``G1 X Y`` line then ``Stopped at height %.3f mm`` (``G30 S-1``)."""
    off = offset or ProbeOffset()
    q = np.asarray(nozzle_mm, dtype=float).reshape(-1, 3)
    out = []
    for x, y, z in q.tolist():
        if firmware == "klipper":
            out.append(f"// probe at {x:.3f},{y:.3f} is z={z:.6f}")
        elif firmware == "marlin":
            out.append(f"Bed X: {x + off.x_mm:.3f} Y: {y + off.y_mm:.3f} Z: {z + off.z_mm:.3f}")
        elif firmware == "rrf":
            out += [f"G1 X{x:.3f} Y{y:.3f} F6000", "G30 S-1", f"Stopped at height {z:.3f} mm"]
        else:
            raise ParameterError(f"firmware {firmware!r}: expected one of {', '.join(FIRMWARE_FORMATS)}")
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- bed and height maps
@dataclass(frozen=True)
class BedPlane:
    """The bed, printer frame: ``z = height_mm + slope_x * x + slope_y * y`` (mm)."""

    height_mm: float
    slope_x: float
    slope_y: float

    def z(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        return self.height_mm + self.slope_x * np.asarray(x, float) + self.slope_y * np.asarray(y, float)

    @property
    def tilt_deg(self) -> float:
        """The angle between the bed and the printer's XY plane, deg."""
        return math.degrees(math.atan(math.hypot(self.slope_x, self.slope_y)))

    def to_dict(self) -> dict[str, float]:
        return {"height_mm": self.height_mm, "slope_x_mm_per_mm": self.slope_x,
                "slope_y_mm_per_mm": self.slope_y, "tilt_deg": self.tilt_deg}


def bed_grid(radius_mm: float, step_mm: float | None = None) -> NDArray[np.float64]:
    """Points ``(m, 2)`` mm of a square grid clipped to the disc of ``radius_mm`` (about 41
    points across)."""
    if not (math.isfinite(radius_mm) and radius_mm > 0):
        raise ParameterError(f"bed radius: expected a finite number > 0 mm, got {radius_mm}")
    step = step_mm or radius_mm / 20.0
    k = np.arange(-math.floor(radius_mm / step), math.floor(radius_mm / step) + 1) * step
    X, Y = np.meshgrid(k, k)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    return pts[np.hypot(pts[:, 0], pts[:, 1]) <= radius_mm * (1 + 1e-12)]


def height_error(actual, model, xy: ArrayLike, bed: BedPlane) -> NDArray[np.float64]:
    """The nozzle's height above ``bed`` (mm, ``(m,)``) where the firmware with kinematics
    ``model`` commands ``(x, y, 0)``, on the ``actual`` robot; NaN where either cannot reach."""
    p = np.asarray(xy, dtype=float)
    m = _low(model, -100.0)
    a = _low(actual, -100.0)
    q = np.column_stack([p, np.zeros(len(p))])
    s, ok = m.inverse(m.to_paper(q), unreachable="mask")
    pts, ok2 = a.forward(np.where(ok[:, None], s, 0.0), unreachable="mask")
    n = a.to_machine(pts)
    e = n[:, 2] - bed.z(n[:, 0], n[:, 1])
    return np.where(ok & ok2, e, np.nan)


def _bed_rotation(slope_x: float, slope_y: float) -> NDArray[np.float64]:
    """The smallest rotation ``(3, 3)`` taking the normal of the plane ``z = h + sx x + sy y``
    (printer frame) to +Z (Rodrigues' formula about the horizontal axis ``normal x Z``)."""
    n = np.array([-slope_x, -slope_y, 1.0]) / math.sqrt(1.0 + slope_x**2 + slope_y**2)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(n, z)
    s, c = float(np.linalg.norm(axis)), float(n @ z)
    if s == 0.0:
        return np.eye(3)
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def robot_in_bed_frame(robot, bed: BedPlane):
    """The linear Delta ``robot`` expressed in the frame of ``bed``: the same machine (the same
    nozzle for the same carriage positions), its coordinates turned and shifted so that the bed
    is ``z = 0`` (the bed's point above the old origin is the new origin; the turn is the
    smallest one levelling the bed, about a horizontal axis).

    Exact, with no approximation, because the linear Delta's parameters can hold any rigid
    motion of the whole machine: the shift is a change of the tool offset (``dtool_x/y/z``: the
    bed's height goes into ``dtool_z``); the turn turns every tower (a common tower tilt, in each
    tower's radial and tangential tilt), moves each tower's foot off the bed plane (slid back
    along its tower: a change of its endstop, the bed's tilt as endstop differences) and sideways
    (a change of its radius and angle, second order in the tilt), and turns the tool offset;
    the rods are unchanged. The commanded carriage positions, the endstops and the bed limit
    (``min_z``) keep their meaning. ``bed`` is in ``robot``'s machine frame.

    Returns a :class:`~deltacomp.linear.LinearDeltaRobot`; for a firmware (``deltacomp gcode
    --robot``) it puts the nozzle on the bed at commanded ``z = 0``
    (:func:`bed_frame_residual_mm` checks it).
    """
    from .linear import kinematics as lk

    if getattr(robot.family, "name", None) != "linear":
        raise ParameterError(f"robot_in_bed_frame: a linear Delta is needed, got a {robot.family.name} robot")
    # the bed plane in the model's own printer frame (the robot file's [frame] may differ)
    probe = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    pm = np.column_stack([probe, bed.z(probe[:, 0], probe[:, 1])])
    pk = lk.to_printer(robot.to_paper(pm))
    normal = np.cross(pk[1] - pk[0], pk[2] - pk[0])
    sx, sy = -normal[0] / normal[2], -normal[1] / normal[2]
    h = float(pk[0, 2] - sx * pk[0, 0] - sy * pk[0, 1])
    Q = _bed_rotation(sx, sy)
    ch = robot.chains()
    foot, _, _, n, nn = lk.tower_frames(ch)          # (3, 3): feet on the bed plane z = 0, directions
    d = (n / nn[:, None]) @ Q.T                      # the turned tower directions
    f = foot @ Q.T                                   # the turned feet, off z = 0 by the tilt
    lam = f[:, 2] / d[:, 2]
    f = f - lam[:, None] * d                         # slid along the tower back to z = 0
    radius = np.hypot(f[:, 0], f[:, 1])
    angle0 = np.asarray(ch.angle, dtype=float)
    angle = angle0 + np.angle(np.exp(1j * (np.arctan2(f[:, 1], f[:, 0]) - angle0)))
    er = np.column_stack([np.cos(angle), np.sin(angle), np.zeros(3)])
    et = np.column_stack([-np.sin(angle), np.cos(angle), np.zeros(3)])
    tilt_r = np.arctan(-np.einsum("ij,ij->i", d, er) / d[:, 2])
    tilt_t = np.arctan(np.einsum("ij,ij->i", d, et) / d[:, 2])
    tool = Q @ np.array([float(ch.tool_x[0]), float(ch.tool_y[0]), float(ch.tool_z[0])])
    tool = tool - Q @ np.array([0.0, 0.0, h])        # the new origin: the bed point above the old one
    e = robot.errors
    return robot.with_errors(
        dradius=tuple((radius - robot.delta_radius).tolist()),
        dangle=tuple((angle - np.asarray(robot.tower_angle, dtype=float)).tolist()),
        dendstop=tuple((np.asarray(ch.carriage, dtype=float) + lam).tolist()),
        tilt_radial=tuple(tilt_r.tolist()), tilt_tangential=tuple(tilt_t.tolist()),
        darm=e.darm, dtool_x=float(tool[0]), dtool_y=float(tool[1]), dtool_z=float(tool[2]))


def bed_frame_residual_mm(robot, folded, bed: BedPlane, xy: ArrayLike) -> NDArray[np.float64]:
    """Where ``folded`` (:func:`robot_in_bed_frame` of ``robot`` and ``bed``) is commanded to
    ``(x, y, 0)`` at the points ``xy (m, 2)``, the height (mm, ``(m,)``) of ``robot``'s nozzle
    for the same carriage positions above ``bed``: 0 up to rounding when the two are one
    machine; NaN where either cannot reach."""
    p = np.asarray(xy, dtype=float)
    f, r = _low(folded, -100.0), _low(robot, -100.0)
    s, ok = f.inverse(f.to_paper(np.column_stack([p, np.zeros(len(p))])), unreachable="mask")
    pts, ok2 = r.forward(np.where(ok[:, None], s, 0.0), unreachable="mask")
    n = r.to_machine(pts)
    return np.where(ok & ok2, n[:, 2] - bed.z(n[:, 0], n[:, 1]), np.nan)


def _stats(e: NDArray[np.float64]) -> dict[str, float]:
    v = e[np.isfinite(e)]
    if not v.size:
        return {"rms_mm": math.nan, "max_abs_mm": math.nan, "range_mm": math.nan, "mean_mm": math.nan}
    return {"rms_mm": float(np.sqrt(np.mean(v * v))), "max_abs_mm": float(np.max(np.abs(v))),
            "range_mm": float(v.max() - v.min()), "mean_mm": float(v.mean())}


@dataclass(frozen=True)
class HeightMap:
    """The bed's height error before and after, on a grid over the probed disc.

    Attributes
    ----------
    xy_mm : ndarray, (m, 2)
        Grid points, printer frame.
    before_mm, after_mm : ndarray, (m,)
        Nozzle height above the bed at commanded ``z = 0`` with the current and the new
        configuration (on the fitted robot), mm.
    radius_mm : float
    """

    xy_mm: NDArray[np.float64]
    before_mm: NDArray[np.float64]
    after_mm: NDArray[np.float64]
    radius_mm: float

    def stats(self) -> dict[str, dict[str, float]]:
        return {"before": _stats(self.before_mm), "after": _stats(self.after_mm)}


# --------------------------------------------------------------------------- firmware fit


def _geometry_vector(geom, single_radius: bool) -> NDArray[np.float64]:
    r = geom.radius[:1] if single_radius else geom.radius
    return np.concatenate([r, geom.angle_deg, geom.arm, geom.trigger]).astype(float)


def _geometry_from_vector(geom, v: NDArray[np.float64], single_radius: bool):
    k = 1 if single_radius else 3
    radius = np.full(3, v[0]) if single_radius else v[:3].copy()
    return replace(geom, radius=radius, angle_deg=v[k:k + 3].copy(), arm=v[k + 3:k + 6].copy(),
                   trigger=v[k + 6:k + 9].copy())


def _lateral_points(controller, radius_mm: float) -> NDArray[np.float64]:
    """Nozzle points ``(k, 3)`` (printer frame) where the firmware fit holds the firmware's XY
    mapping: 3 heights from the bed up 100 mm (less where the carriages would pass their
    endstops at the rim), each the centre and 12 points at half and at the full probed radius."""
    top = 100.0
    if controller.endstop is not None:
        reach = min(controller.endstop) - math.sqrt(max(controller.arm_length**2
                                                        - (controller.delta_radius - radius_mm) ** 2, 0.0)) - 1.0
        top = min(top, reach)
    top = max(top, 1.0)
    t = np.radians(np.arange(0, 360, 60))
    ring = np.concatenate([[[0.0, 0.0]], 0.5 * radius_mm * np.column_stack([np.cos(t), np.sin(t)]),
                           radius_mm * np.column_stack([np.cos(t + np.pi / 6), np.sin(t + np.pi / 6)])])
    pts = np.concatenate([np.column_stack([ring, np.full(len(ring), z)]) for z in (0.0, 0.5 * top, top)])
    ok = np.isfinite(_low(controller, -100.0).inverse(controller.to_paper(pts), unreachable="nan")).all(-1)
    return pts[ok]


#: Weight of the firmware's lateral change in :func:`conform_geometry`: 1 mm RMS of XY change
#: costs as much as 0.1 mm RMS of height error on the bed. Measured on the built-in printer with
#: three sets of errors (endstops and radii; every kind; endstops and tower tilts), 29 Klipper
#: probe points, 0.01 mm noise: weights 0.1 / 0.3 / 1.0 left true height errors of 0.014-0.017 /
#: 0.031-0.043 / 0.07-0.14 mm RMS (from 0.13-0.43) and true 3-D errors in the volume of 0.36-1.45 /
#: 0.35-1.47 / 0.38-1.50 mm RMS (from 0.41-1.60). Holding the XY of the *fitted* robot instead of
#: the current configuration's made the 3-D error worse (0.41 -> 1.70 mm with tower tilts): the
#: probe heights do not pin down the fitted robot's XY.
LATERAL_WEIGHT = 0.1


def conform_geometry(actual, geom, xy: ArrayLike, bed: BedPlane, *, lateral_mm: ArrayLike | None = None,
                     lateral_weight: float | None = None, single_radius: bool = True,
                     iterations: int = 8):
    """The firmware geometry, starting from ``geom`` (a
    :class:`~deltacomp.firmware.linear.FirmwareGeometry`: the current configuration's), whose
    commanded ``z = 0`` puts the ``actual`` robot's nozzle on ``bed`` over the points ``xy``,
    changing the firmware's XY mapping as little as it can.

    Least squares (Gauss-Newton, finite differences) over what the firmware holds (its radius,
    tower angles, rod lengths and trigger coordinates) of the height errors on the bed (RMS) and,
    weighted by ``lateral_weight``, of the XY displacement (RMS) of the new model against the
    start at the nozzle points ``lateral_mm (k, 3)`` (printer frame): probe heights cannot see the
    printer's XY scale (rod length against radius), so what the heights do not ask for is left as
    the current configuration has it.

    Returns the geometry, and the RMS height error (mm) at the start and at the end."""
    from .firmware.linear import robot_from_geometry

    lateral_weight = LATERAL_WEIGHT if lateral_weight is None else float(lateral_weight)
    pts = np.asarray(xy, dtype=float)
    start_model = _low(robot_from_geometry(geom, "<fit>"), -100.0)
    lat = None if lateral_mm is None else np.asarray(lateral_mm, dtype=float).reshape(-1, 3)
    if lat is not None:
        s0 = start_model.inverse(start_model.to_paper(lat))
    m, k = len(pts), (0 if lat is None else len(lat))

    def parts(v):
        try:
            model = robot_from_geometry(_geometry_from_vector(geom, v, single_radius), "<fit>")
        except DeltaCompError:
            return None, None
        e = height_error(actual, model, pts, bed)
        if lat is None:
            return e, np.zeros(0)
        moved = model.to_machine(_low(model, -100.0).forward(s0, unreachable="nan"))[:, :2] - lat[:, :2]
        return e, moved.ravel()

    def residual(v):
        e, d = parts(v)
        if e is None or not (np.isfinite(e).all() and np.isfinite(d).all()):
            return None
        return np.concatenate([e / math.sqrt(m), lateral_weight * d / math.sqrt(max(k, 1))])

    v = _geometry_vector(geom, single_radius)
    r = residual(v)
    if r is None:
        raise DeltaCompError("the firmware fit: the fitted robot cannot reach the whole probed disc "
                             "with the firmware's model")
    start = float(np.sqrt(np.sum(r[:m] ** 2)))
    h = 1e-4  # mm and deg: the residuals are smooth, central differences are good to ~1e-8
    for _ in range(iterations):
        J = np.empty((r.size, v.size))
        for j in range(v.size):
            dv = np.zeros_like(v)
            dv[j] = h
            rp, rm = residual(v + dv), residual(v - dv)
            J[:, j] = 0.0 if rp is None or rm is None else (rp - rm) / (2 * h)
        scale = np.linalg.norm(J, axis=0)
        scale = np.where(scale > 1e-12, scale, 1.0)
        dx, *_ = np.linalg.lstsq(J / scale, -r, rcond=1e-10)
        step = dx / scale
        for _ in range(6):  # halve a step that does not lower the cost
            r_new = residual(v + step)
            if r_new is not None and float(r_new @ r_new) < float(r @ r):
                break
            step = step / 2
        else:
            break
        done = float(r @ r) - float(r_new @ r_new) < 1e-12 * max(float(r @ r), 1e-30)
        v, r = v + step, r_new
        if done:
            break
    return _geometry_from_vector(geom, v, single_radius), start, float(np.sqrt(np.sum(r[:m] ** 2)))


# --------------------------------------------------------------------------- the job
@dataclass(frozen=True)
class PrinterJobResult:
    """What :func:`run_printer_job` found.

    Attributes
    ----------
    readings : ProbeReadings
    firmware : str
    controller : LinearDeltaRobot
        The firmware's current kinematics.
    calibration : CalibrationResult
        The fit (robot, identifiability, standard errors, residuals, outliers).
    robot : LinearDeltaRobot
        The fitted printer in the bed's frame (:func:`robot_in_bed_frame`: the bed at ``z = 0``,
        the fitted bed's height and tilt folded into the robot's parameters), with the
        controller's bed limit: the robot of ``robot.toml``, for ``deltacomp gcode --robot``.
        The fit itself, in the printer frame with the bed apart, is ``calibration.robot``.
    bed : BedPlane
        The fitted bed (where the nozzle should be at commanded ``z = 0``), printer frame (of the
        current configuration; in :attr:`robot`'s frame it is ``z = 0``).
    model : LinearDeltaRobot
        The firmware's new kinematics (the new configuration read back).
    config_text : str
        The firmware's new configuration lines.
    unrepresentable : list
        What the firmware cannot hold of the fitted robot (:func:`deltacomp.firmware.unrepresentable`).
    heights : HeightMap
    direct_after_rms_mm : float
        The height error's RMS of the fitted robot mapped onto the firmware without the
        firmware fit (:func:`conform_geometry`), mm.
    volume_error : dict
        How much the XY of a move changes (RMS and max, mm) from the current to the new
        configuration (``new_configuration``) and to the fitted robot mapped onto the firmware as
        it is (``fitted_robot_as_is``), over 3 heights 0 to 100 mm above the bed
        (less where the carriages reach their endstops).
    residual_before_mm, residual_after_mm : ndarray, (n,)
        Each trigger's distance from the fitted bed on the start and the fitted robot.
    probe_radius_mm : float
        The probed disc's radius (the farthest trigger from the bed centre), mm.
    notes : tuple of str
        Further lines of the report.
    bed_frame_check_mm : float
        The largest height of the fitted robot's nozzle above the fitted bed where :attr:`robot`
        is commanded to ``z = 0`` over the probed disc, mm (rounding level: checked below 1e-6).
    kinematics_source : str
        Where the current kinematics came from, in words (the report's first line).
    level_bed : bool
        The fit assumed a level bed (``level_bed=True``: its tilts held at 0, only its height
        fitted).
    """

    readings: ProbeReadings
    firmware: str
    controller: Any
    calibration: Any
    robot: Any
    bed: BedPlane
    model: Any
    config_text: str
    unrepresentable: list
    heights: HeightMap
    direct_after_rms_mm: float
    volume_error: dict
    residual_before_mm: NDArray[np.float64]
    residual_after_mm: NDArray[np.float64]
    probe_radius_mm: float = 0.0
    notes: tuple[str, ...] = field(default_factory=tuple)
    bed_frame_check_mm: float = 0.0
    kinematics_source: str = ""
    level_bed: bool = False

    # ----------------------------------------------------------------- report
    def identifiability_lines(self) -> list[str]:
        """What the probe points can and cannot identify, in words and numbers (a few lines;
        ``calibration.json`` has every parameter and direction)."""
        cal = self.calibration
        idf = cal.identifiability
        robot_names = list(self.controller.family.parameters.vector_names())
        fitted_robot = [n for n in cal.fitted if n in robot_names]
        capped = set(cal.capped)
        lines = [
            f"{len(self.readings)} probe points (r <= {self.probe_radius_mm:.1f} mm) identify "
            f"{idf.rank} of {len(idf.names)} parameters ({len(robot_names)} of the printer, "
            f"{len(idf.names) - len(robot_names)} of the bed), condition number {idf.condition_number:.3g}; "
            f"fitted: {len(fitted_robot)} of the printer and the bed (+- 1 standard error; *: others "
            "folded in):",
        ]
        parts = []
        for n in fitted_robot:
            p = cal.parameter(n)
            star = "*" if p.estimates != n else ""
            if p.unit == "rad":
                parts.append(f"{n}{star} {math.degrees(p.estimate):+.3g} +- {math.degrees(p.std_error):.2g} deg")
            else:
                parts.append(f"{n}{star} {p.estimate:+.3g} +- {p.std_error:.2g} {p.unit}")
        if parts:
            lines.append("  " + "; ".join(parts))
        if cal.capped_note:  # too few triggers for every parameter the points could identify
            lines.append(cal.capped_note + ("" if self.level_bed else
                         " (a bed trammed level: --level-bed gives its two tilts to the printer, "
                         "as Klipper's DELTA_CALIBRATE assumes)"))
        # not seen at all (rounding level, the exact rank's bound): the exact dependencies (the
        # short ones written out) and the nozzle motions the readings do not change; what is
        # seen faintly is "kept" or "nearly invisible" below
        exact = [d for d in idf.dependencies if d.exact and d.fixed not in capped]
        short = [d for d in exact if len(d.coefficients) <= 4]
        if exact or idf.invisible:
            # capped: too few triggers leave more undetermined than a flat bed can never see
            head = (f"not determined by these {len(self.readings)} triggers (the readings do not change; "
                    "more triggers separate some): " if capped else
                    "cannot identify at all (the readings do not change): ")
            text = head + "; ".join(d.direction for d in short)
            if len(short) < len(exact):
                text += (f"{'; and ' if short else ''}{len(exact) - len(short)} longer combination(s) of "
                         + ", ".join(d.fixed for d in exact if d not in short) + " (calibration.json)")
            if idf.invisible:
                text += "; nozzle motions: " + _motions_text(idf.invisible)
            lines.append(text)
        kept = [n for n in robot_names if n not in cal.fitted and n not in capped]
        if kept:
            lines.append(f"kept at the current configuration's values (not seen, or too faintly): "
                         f"{', '.join(kept)}")
        for b in idf.nearly_invisible[:1]:
            share = 100 * max(b.motion.values())
            lines.append(f"nearly invisible to the probe (moves the nozzle, hardly the readings): {_motions_text([b])} "
                         f"({share:.0f}%), visibility {b.visibility:.2g} mm per mm of nozzle motion: {b.direction}")
        return lines

    def _pulling_trigger(self) -> tuple[int, float, float] | None:
        """In a least-squares fit (robust losses leave such triggers out), the trigger that pulls
        it: the largest outlier the fit named, or one far beyond the others
        (:func:`suspect_trigger`); ``(index, residual mm, the others' robust RMS mm)`` or None."""
        if self.calibration.loss != "linear":
            return None
        bad = suspect_trigger(self.residual_after_mm)
        if bad is None and self.calibration.outliers:
            r = np.abs(self.residual_after_mm)
            k = int(np.nanargmax(r))
            rest = np.delete(r, k)
            bad = (k, float(self.residual_after_mm[k]), 1.4826 * float(np.nanmedian(rest)))
        return bad

    def summary_lines(self) -> list[str]:
        """The report's lines for a terminal and ``summary.txt``, prose wrapped at
        :data:`SUMMARY_WIDTH` columns (:func:`wrap_prose`); ``to_dict`` keeps the
        identifiability lines whole."""
        cal = self.calibration
        st = self.heights.stats()
        b, a = st["before"], st["after"]
        source = f" from {self.kinematics_source}" if self.kinematics_source else ""
        fit = (f"fit: {'converged' if cal.converged else 'NOT converged'}; probe residual RMS "
               f"{cal.before.rms_mm('probe'):.4g} mm before, {cal.after.rms_mm('probe'):.4g} mm after")
        bad = self._pulling_trigger()
        if bad is None:
            fit += " (the probe's noise floor)"
        else:
            k, r, robust = bad
            fit += (f"; but a trigger far off the others pulls the fit: {self.readings.labels()[k]} "
                    f"({r:+.3g} mm from the fitted bed, {abs(r) / robust:.0f} times the others' robust "
                    f"RMS {robust:.2g} mm; a missed or double trigger?): run again with --loss soft_l1, "
                    "which names such triggers and leaves them out")
        lines = [
            f"deltacomp printer: {len(self.readings)} probe triggers from {self.readings.source} "
            f"({self.readings.format} format), firmware {self.firmware}; current kinematics"
            f"{source}: {kinematics_words(self.controller)}",
            fit,
            (f"bed: {self.bed.height_mm:+.3f} mm at the centre, assumed level (--level-bed: its tilts "
             "held at 0, not fitted)" if self.level_bed else
             f"bed: {self.bed.height_mm:+.3f} mm at the centre, tilt {self.bed.tilt_deg:.3f} deg "
             f"(slope x {self.bed.slope_x * 100:+.3f} %, y {self.bed.slope_y * 100:+.3f} %)"),
            f"height error over the bed (r <= {self.heights.radius_mm:.0f} mm, nozzle at commanded z = 0): "
            f"before RMS {b['rms_mm']:.3f} mm, range {b['range_mm']:.3f} mm; after RMS {a['rms_mm']:.3f} mm, "
            f"range {a['range_mm']:.3f} mm (fitted robot; without the firmware fit {self.direct_after_rms_mm:.3f} mm)",
            f"XY change of the firmware's model up to 100 mm over the bed: RMS "
            f"{self.volume_error['new_configuration']['rms_mm']:.3f} mm, max "
            f"{self.volume_error['new_configuration']['max_mm']:.3f} mm (fitted robot as is: "
            f"{self.volume_error['fitted_robot_as_is']['rms_mm']:.3f} mm); a probe cannot see the XY "
            "scale (rods against radius): kept as it was",
        ]
        lines += self.identifiability_lines()
        if self.unrepresentable:
            held = {}
            for u in self.unrepresentable:
                held.setdefault(u.name, []).append("ABC"[u.chain - 1] if u.chain else "")
            lines.append(f"{self.firmware} cannot hold (traded by the firmware fit for what it holds): "
                         + ", ".join(f"{k} ({'/'.join(v)})" if any(v) else k for k, v in held.items()))
        if cal.outliers:
            kept = " (kept in this least-squares fit: --loss soft_l1 leaves them out)" if cal.loss == "linear" \
                else " (left out of the final fit)"
            lines.append(f"{len(cal.outliers)} outlier trigger(s){kept}: " + "; ".join(
                f"{o.row} ({o.residual_mm:.3g} mm)" for o in cal.outliers[:5]))
        lines += list(self.notes)
        return [w for line in lines for w in wrap_prose(line)]

    def to_dict(self) -> dict[str, Any]:
        from .io import json_safe

        bad = self._pulling_trigger()
        return json_safe({
            "firmware": self.firmware,
            "current_kinematics": {"source": self.kinematics_source, "geometry": kinematics_words(self.controller)},
            "robot_toml": {"frame": "the bed's: the fitted bed is z = 0 (robot_in_bed_frame)",
                           "bed_check_max_mm": self.bed_frame_check_mm},
            "suspect_trigger": None if bad is None else {
                "row": self.readings.labels()[bad[0]], "residual_mm": bad[1], "others_robust_rms_mm": bad[2],
                "advice": "--loss soft_l1"},
            "probe": {"source": self.readings.source, "format": self.readings.format,
                      "n_triggers": len(self.readings), "trigger_height_mm": self.readings.trigger_height_mm,
                      "probe_xy_mm": list(self.readings.probe_xy_mm), "radius_mm": self.probe_radius_mm},
            "bed": self.bed.to_dict() | {"assumed_level": self.level_bed},
            "height_error": self.heights.stats() | {"direct_after_rms_mm": self.direct_after_rms_mm,
                                                    "radius_mm": self.heights.radius_mm},
            "volume_error": self.volume_error,
            "unrepresentable": [{"name": u.name, "index": u.chain, "value": u.value, "unit": u.unit,
                                 "note": u.note} for u in self.unrepresentable],
            "identifiability_report": self.identifiability_lines(),
            "calibration": self.calibration.to_dict(),
        })


#: A blind direction's motion shares (the calibration's internal frame, Y up) in printer words.
_MOTION_WORDS = {"x": "X shift", "z": "Y shift", "y": "Z shift", "turn_y": "turn about Z",
                 "lateral_scale": "XY scale", "other": "other"}


def _motions_text(blind) -> str:
    """The main nozzle motion of each direction of ``blind``, in printer words, each once with its
    count: ``'X shift, Y shift, turn about Z, 2 other'``."""
    counts: dict[str, int] = {}
    for b in blind:
        counts[_MOTION_WORDS.get(max(b.motion, key=b.motion.get), "other")] = counts.get(
            _MOTION_WORDS.get(max(b.motion, key=b.motion.get), "other"), 0) + 1
    return ", ".join(k if n == 1 else f"{n} {k}" for k, n in counts.items())


def _bed_from_fit(cal, readings: ProbeReadings) -> BedPlane:
    """The bed in nozzle coordinates: the fitted plane of the nozzle at the triggers (internal
    frame: ``y = h + x tan(tx) + z tan(tz)``; printer frame ``(X, Y, Z) = (x, -z, y)``), lowered
    by the trigger height and moved by the probe's offset."""
    h = cal.parameter("surface_bed_height").estimate
    ax = math.tan(cal.parameter("surface_bed_tilt_x").estimate)
    ay = -math.tan(cal.parameter("surface_bed_tilt_z").estimate)
    ox, oy = readings.probe_xy_mm
    return BedPlane(h - readings.trigger_height_mm - ax * ox - ay * oy, ax, ay)


def _lateral_change(old, new, pts: NDArray[np.float64]) -> dict[str, float]:
    """How far the XY of a move moves (RMS and max, mm) when the firmware's model goes from
    ``old`` to ``new``: ``new.forward(old.inverse(p)) - p`` at the nozzle points ``pts (k, 3)``
    of the printer frame, horizontal part."""
    o, n = _low(old, -100.0), _low(new, -100.0)
    d = n.to_machine(n.forward(o.inverse(o.to_paper(pts)), unreachable="nan"))[:, :2] - pts[:, :2]
    v = np.hypot(d[:, 0], d[:, 1])
    v = v[np.isfinite(v)]
    return {"rms_mm": float(np.sqrt(np.mean(v * v))) if v.size else math.nan,
            "max_mm": float(v.max()) if v.size else math.nan, "n_points": int(v.size)}


def _residuals(robot, carriages, bed_nozzle: BedPlane) -> NDArray[np.float64]:
    n = robot.to_machine(_low(robot, -100.0).forward(carriages, unreachable="nan"))
    return n[:, 2] - bed_nozzle.z(n[:, 0], n[:, 1])


def kinematics_words(robot) -> str:
    """A linear Delta's geometry in a few words: ``'delta_radius 140 mm, arm_length 250 mm,
    endstops 300 mm'`` (a per-tower value as its three)."""
    def mm(v) -> str:
        v = [float(x) for x in np.atleast_1d(v)]
        return f"{v[0]:.6g} mm" if max(v) == min(v) else "/".join(f"{x:.6g}" for x in v) + " mm"

    ch = robot.chains()
    words = [f"delta_radius {mm(ch.radius)}", f"arm_length {mm(ch.arm)}"]
    if robot.endstop is not None:
        words.append(f"endstops {mm(robot.endstop)}")
    return ", ".join(words)


#: A probe residual this many times the others' robust RMS is called a suspect trigger.
SUSPECT_FACTOR = 5.0


def suspect_trigger(residual_mm: ArrayLike) -> tuple[int, float, float] | None:
    """The trigger far beyond the others: ``(index, its residual mm, the others' robust RMS mm)``
    when the largest ``|residual|`` exceeds :data:`SUSPECT_FACTOR` times the robust RMS of the
    others (1.4826 times their median absolute residual: the RMS of normal noise, unmoved by one
    bad trigger), else None."""
    r = np.abs(np.asarray(residual_mm, dtype=float))
    ok = np.flatnonzero(np.isfinite(r))
    if ok.size < 4:
        return None
    k = int(ok[np.argmax(r[ok])])
    rest = np.delete(r, k)
    rest = rest[np.isfinite(rest)]
    robust = 1.4826 * float(np.median(rest))
    if robust > 0 and r[k] > SUSPECT_FACTOR * robust:
        return k, float(np.asarray(residual_mm, dtype=float)[k]), robust
    return None


def run_printer_job(readings: ProbeReadings, controller, firmware: str, *, loss: str = "linear",
                    rtol: float | None = None, kinematics_source: str = "",
                    current_config: str | None = None, level_bed: bool = False) -> PrinterJobResult:
    """The printer job on probe ``readings`` of a printer whose firmware ``firmware`` runs the
    kinematics ``controller`` (a :class:`~deltacomp.linear.LinearDeltaRobot`, printer frame;
    ``kinematics_source``: where they came from, in words, for the report's first line;
    ``current_config``: the firmware's current configuration text, whose settings outside the
    kinematics the new one keeps, e.g. RepRapFirmware's printable radius ``M665 B``;
    ``level_bed``: assume the bed is level (:attr:`~deltacomp.calibration.ProbeSetup.level`: its
    tilts held at 0, only its height fitted, as Klipper's ``DELTA_CALIBRATE`` assumes), which
    leaves two more of few triggers to the printer's parameters).

    With fewer triggers than the parameters the points could identify (Klipper's 7
    ``DELTA_CALIBRATE`` points), the fit keeps those the triggers see best and says which it left
    out (:attr:`~deltacomp.calibration.CalibrationResult.capped`).

    Raises a :class:`~deltacomp.exceptions.DeltaCompError` (one line) for a trigger the
    controller cannot reach (naming its line), too few triggers, or a fit that fails."""
    from .calibration import Measurements, calibrate
    from .calibration.kinds import PROBE, ProbeSetup
    from .firmware import unrepresentable
    from .firmware.linear import firmware_geometry, get_linear_firmware, robot_from_geometry

    if getattr(controller.family, "name", None) != "linear":
        raise ParameterError(f"deltacomp printer: the firmware's kinematics must be a linear Delta "
                             f"([robot] family = \"linear\"), got a {controller.family.name} robot")
    if firmware not in FIRMWARE_FORMATS:
        raise ParameterError(f"firmware {firmware!r}: expected one of {', '.join(FIRMWARE_FORMATS)}")
    fw = get_linear_firmware(firmware)
    q = readings.nozzle_mm
    start = _low(controller, float(np.min(q[:, 2])) - 10.0)
    carriages, ok = start.inverse(start.to_paper(q), unreachable="mask")
    if not ok.all():
        bad = np.flatnonzero(~ok)
        parts = [f"line {readings.lines[i]} ({q[i, 0]:.6g}, {q[i, 1]:.6g}, {q[i, 2]:.6g}) mm"
                 for i in bad[:_MAX_LISTED]]
        raise InputFileError(f"{readings.source}: {bad.size} of {len(q)} probe trigger(s) the firmware's "
                             f"kinematics cannot reach: " + "; ".join(parts)
                             + " (wrong --firmware, --config or --robot?)")
    radius = float(np.max(np.hypot(q[:, 0], q[:, 1])))
    if not radius > 1.0:
        raise InputFileError(f"{readings.source}: every trigger is within 1 mm of the bed centre; probe "
                             "points spread over the bed are needed")
    rows = PROBE.rows(carriages, labels=readings.labels(), setup=ProbeSetup.of(level=True) if level_bed else None)
    kw = {} if rtol is None else {"rtol": rtol}
    try:
        cal = calibrate(start, Measurements(rows=[rows]), loss=loss, **kw)
    except DeltaCompError as exc:  # say which probe output it was about
        msg = f"{readings.source}: {len(readings)} probe triggers: {exc}"
        try:
            err = type(exc)(msg)
        except TypeError:  # a kind with other constructor arguments
            err = DeltaCompError(msg)
        raise err from None
    fitted = cal.robot
    bed = _bed_from_fit(cal, readings)
    # the nozzle at the triggers: the bed plus the trigger height (and the probe's offset)
    ox, oy = readings.probe_xy_mm
    bed_nozzle = BedPlane(bed.height_mm + readings.trigger_height_mm + bed.slope_x * ox + bed.slope_y * oy,
                          bed.slope_x, bed.slope_y)
    res_before = _residuals(start, carriages, bed_nozzle)
    res_after = _residuals(fitted, carriages, bed_nozzle)
    xy = bed_grid(radius)
    # the fitted robot mapped onto the firmware as it is (for comparison), and the firmware fit:
    # the current configuration changed as little as the flat first layer on the fitted robot needs
    geom0 = firmware_geometry(fitted, single_radius=fw.single_radius)
    direct = robot_from_geometry(fw.import_text(fw.export(geom0), f"<{firmware} export>"), "<export>")
    direct_rms = _stats(height_error(fitted, direct, xy, bed))["rms_mm"]
    lateral = _lateral_points(controller, radius)
    geom_now = firmware_geometry(controller, single_radius=fw.single_radius)
    geom, _, _ = conform_geometry(fitted, geom_now, xy, bed, lateral_mm=lateral, single_radius=fw.single_radius)
    text = fw.export(geom)
    if firmware == "rrf" and current_config is not None:  # the user's printable radius, not ours
        from .firmware.linear_rrf import printable_radius, with_printable_radius

        b = printable_radius(current_config, kinematics_source or "<current configuration>")
        if b is not None:
            text = with_printable_radius(text, b)
    model = robot_from_geometry(fw.import_text(text, f"<{firmware} export>"), "<export>")
    before = height_error(fitted, controller, xy, bed)
    after = height_error(fitted, model, xy, bed)
    heights = HeightMap(xy, before, after, radius)
    volume = {"new_configuration": _lateral_change(controller, model, lateral),
              "fitted_robot_as_is": _lateral_change(controller, direct, lateral)}
    lost = unrepresentable(firmware, fitted)
    # the robot file's robot: the fitted printer in the bed's frame (the bed at z = 0), so that
    # `deltacomp gcode --robot` puts a first layer commanded at z = h at h above the bed
    folded = replace(robot_in_bed_frame(fitted, bed), min_z=controller.min_z)
    check = float(np.nanmax(np.abs(bed_frame_residual_mm(fitted, folded, bed, xy))))
    if not check <= 1e-6:
        raise DeltaCompError(f"the fitted robot in the bed's frame misses the fitted bed by {check:.3g} mm "
                             "at commanded z = 0 (expected 0 up to rounding): please report this")
    return PrinterJobResult(readings=readings, firmware=firmware, controller=controller, calibration=cal,
                            robot=folded, bed_frame_check_mm=check,
                            bed=bed, model=model, config_text=text, unrepresentable=lost, heights=heights,
                            direct_after_rms_mm=direct_rms, volume_error=volume,
                            residual_before_mm=res_before, residual_after_mm=res_after,
                            probe_radius_mm=radius, kinematics_source=kinematics_source, level_bed=bool(level_bed))


# --------------------------------------------------------------------------- figure
def plot_height_maps(result: PrinterJobResult, fig=None):
    """The bed's height error before and after (two panels, printer frame X, Y in mm, one colour
    scale in mm, the probe points marked). Returns the Figure."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    hm = result.heights
    if fig is None:
        fig = plt.figure(figsize=(10.5, 4.8))
    axes = fig.subplots(1, 2)
    vals = np.concatenate([hm.before_mm, hm.after_mm])
    lim = float(np.nanmax(np.abs(vals))) if np.isfinite(vals).any() else 1.0
    lim = max(lim, 1e-3)
    norm = TwoSlopeNorm(vcenter=0.0, vmin=-lim, vmax=lim)
    levels = np.linspace(-lim, lim, 25)  # one scale for both panels: the same colour, the same mm
    st = hm.stats()
    q = result.readings.nozzle_mm
    for ax, e, what in ((axes[0], hm.before_mm, "before: current configuration"),
                        (axes[1], hm.after_mm, "after: new configuration")):
        ok = np.isfinite(e)
        ax.tricontourf(hm.xy_mm[ok, 0], hm.xy_mm[ok, 1], e[ok], levels=levels, cmap="RdBu_r", norm=norm,
                       extend="both")
        ax.plot(q[:, 0], q[:, 1], "k.", ms=4, label="probe points")
        t = np.linspace(0, 2 * np.pi, 200)
        ax.plot(hm.radius_mm * np.cos(t), hm.radius_mm * np.sin(t), "k-", lw=0.6)
        s = st["before" if e is hm.before_mm else "after"]
        ax.set_title(f"{what}\nRMS {s['rms_mm']:.3f} mm, range {s['range_mm']:.3f} mm", fontsize=10)
        ax.set_xlabel("X (mm, printer frame)")
        ax.set_aspect("equal")
    axes[0].set_ylabel("Y (mm, printer frame)")
    axes[0].legend(loc="lower left", fontsize=8)
    from matplotlib.cm import ScalarMappable

    cb = fig.colorbar(ScalarMappable(norm=norm, cmap="RdBu_r"), ax=list(axes), shrink=0.9)
    cb.set_label("nozzle height above the bed at commanded z = 0 (mm)")
    fig.suptitle(f"Bed height error, {result.firmware} ({len(result.readings)} probe points, "
                 "on the fitted robot)", fontsize=11)
    return fig
