"""Touch-probe contacts on flat surfaces: ``theta1_deg,theta2_deg,theta3_deg[,surface][,sigma_mm]``,
the driving angles recorded when the probe triggered, one equation per row.

Each surface is a plane, unknown to the fit: its height on the robot's axis and two tilts
(``surface_<name>_height`` mm, ``surface_<name>_tilt_x`` and ``surface_<name>_tilt_z`` rad: the
plane rises by ``tan(tilt_x)`` mm per mm along +x and ``tan(tilt_z)`` along +z; the paper's frame,
Y up). These three parameters per surface are the kind's own (nuisance) parameters, fitted with
the robot. A surface of known height above the reference surface ``bed`` (a gauge block,
:attr:`ProbeSetup.surface_offsets`) shares the bed's three parameters and adds none. The probe tip
is ``probe_offset`` mm below the tool point (fixed, default 0, or fitted:
:attr:`ProbeSetup.fit_probe_offset`). A surface assumed level (:attr:`ProbeSetup.level`: a
printer's bed trammed flat, as Klipper's ``DELTA_CALIBRATE`` assumes) keeps its two tilts at 0:
they stay in the parameter vector, held (:meth:`ProbeKind.held_nuisance`), never fitted.

The equation of a row: the signed distance from the probe tip ``T(theta) - o e_y`` to its row's
plane is 0,

    r = (y - o - h - x tan(tilt_x) - z tan(tilt_z)) / sqrt(1 + tan^2 tilt_x + tan^2 tilt_z).

The rows do not see an instrument frame (the planes are their own frame).

A linear Delta (a Delta 3D printer) has the same rows with its carriage positions at trigger,
``carriage1_mm,carriage2_mm,carriage3_mm[,surface][,sigma_mm]`` (``from_table(table, family)``).
Its internal frame is Y up too (``(X, Z, -Y)`` of the printer's Z-up frame): ``tilt_x`` is the
bed's slope along the printer's +X, ``tilt_z`` along internal +z, the printer's -Y. Commanded
Cartesian triggers go through the controller's inverse without its travel limits (a trigger
below the nominal bed is where the probe was).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...exceptions import ParameterError
from .base import MeasurementError, MeasurementKind, MeasurementRows, _MAX_LISTED, _table_values

__all__ = ["ProbeKind", "ProbeSetup", "PROBE", "DEFAULT_SURFACE"]

#: The surface of rows without a ``surface`` column, and the reference of surface offsets.
DEFAULT_SURFACE = "bed"
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}\Z")


def _check_surface_name(name: Any, where: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ParameterError(f"{where}: a surface name is a letter then up to 63 letters, digits, '_' "
                             f"or '-', got {name!r}")
    return name


@dataclass(frozen=True)
class ProbeSetup:
    """How probe rows are modelled (the kind's options of a block of rows).

    Attributes
    ----------
    surface_offsets : tuple of (str, float)
        Surfaces of known height above :attr:`reference`, mm (a gauge block: ``(('block',
        10.0),)``); they share the reference's height and tilts.
    probe_offset_mm : float
        The probe tip's distance below the tool point, mm (its start value when fitted).
    fit_probe_offset : bool
        Fit ``probe_offset`` (mm) with the robot.
    reference : str
        The surface the offsets are relative to.
    level : bool
        Assume every surface is level (perpendicular to the robot's vertical axis: a printer's
        bed trammed to its towers): its tilts ``surface_<name>_tilt_x``, ``_tilt_z`` are held at
        0 rad, only its height is fitted. Two parameters fewer: a fit from few rows (Klipper's 7
        ``DELTA_CALIBRATE`` points) keeps them for the robot; a bed that is tilted after all
        leaves its tilt in the robot's parameters (the endstops, the tower tilts).
    """

    surface_offsets: tuple[tuple[str, float], ...] = ()
    probe_offset_mm: float = 0.0
    fit_probe_offset: bool = False
    reference: str = DEFAULT_SURFACE
    level: bool = False

    @classmethod
    def of(cls, surface_offsets: Mapping[str, float] | None = None, *, probe_offset_mm: float = 0.0,
           fit_probe_offset: bool = False, reference: str = DEFAULT_SURFACE, level: bool = False) -> "ProbeSetup":
        """A checked setup: surface names, finite offsets (mm), none for the reference itself."""
        _check_surface_name(reference, "reference surface")
        offs = []
        for name, v in dict(surface_offsets or {}).items():
            _check_surface_name(name, f"surface offset {name!r}")
            if name == reference:
                raise ParameterError(f"surface offset {name}: the reference surface {reference!r} has no offset")
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise ParameterError(f"surface offset {name}: expected a number of mm, got {v!r}") from None
            if not math.isfinite(v):
                raise ParameterError(f"surface offset {name}: expected a finite number of mm, got {v!r}")
            offs.append((name, v))
        if not math.isfinite(float(probe_offset_mm)):
            raise ParameterError(f"probe_offset_mm: expected a finite number of mm, got {probe_offset_mm!r}")
        if not isinstance(level, (bool, np.bool_)):
            raise ParameterError(f"level: expected True or False, got {level!r}")
        return cls(tuple(sorted(offs)), float(probe_offset_mm), bool(fit_probe_offset), reference, bool(level))


_DEFAULT_SETUP = ProbeSetup()


@dataclass(frozen=True)
class _Layout:
    """Where each row's plane parameters are in the kind's own parameter vector."""

    names: tuple[tuple[str, str], ...]
    surfaces: tuple[str, ...]           # the parameter surfaces, in order
    group: NDArray[np.int64]            # (n,) each row's parameter surface
    offset: NDArray[np.float64]         # (n,) each row's known height above it, mm
    first: int                          # index of the first surface parameter (1 with a fitted offset)


class ProbeKind(MeasurementKind):
    """A row: the probe tip touches its row's surface at the commanded angles."""

    name = "probe"
    plural = "probe contacts"
    pose_columns = (("theta1_deg", "theta2_deg", "theta3_deg"),)
    value_columns = ()  # no measured value: the contact itself is the measurement
    optional_columns = ("surface", "sigma_mm")
    theta_arrays = ("theta",)
    value_array = "values"
    sigma_array = "sigma"
    value_shape = ()
    sees_frame = False
    frame_pose = None
    plan_unit = "probe points"
    # Probe contacts on flat surfaces see several directions of the robot's parameters 1e4 to 1e6
    # times more faintly than the best one (the lateral translations, distortions of the
    # workspace's shape); fitted, they wander. Measured on the paper's robot with Table-2-size
    # errors, 60 contacts on one bed, 0.01 mm noise: rtol 1e-8 fits 17 parameters, does not
    # converge in 200 evaluations and leaves 0.36 mm RMS height error on the bed (97 mm 3-D);
    # 3e-3 fits 8 and leaves 0.004 mm. 3e-3 was the best of 1e-3, 3e-3 and 1e-2 over the setups
    # of benchmarks/probe_identifiability.py (docs/calibration.md).
    fit_rtol = 3e-3
    # Klipper's 7 DELTA_CALIBRATE triggers: capped to what they see (with a level bed, the same
    # height error as Klipper's own fit, benchmarks/bench_linear_probe.py)
    capped_fit = True

    @property
    def n_equations(self) -> int:
        return 1

    # ------------------------------------------------------------------ rows
    def default_tags(self, n: int) -> tuple[str, ...]:
        return (DEFAULT_SURFACE,) * n

    def rows(self, *theta: ArrayLike, values: ArrayLike | None = None, sigma: ArrayLike | None = None,
             labels: Sequence[str] | None = None, surface: str | Sequence[str] | None = None,
             setup: ProbeSetup | None = None) -> MeasurementRows:
        """Probe rows: the angles ``theta (n, 3)`` rad at the contacts, each on ``surface`` (one
        name or one per row; default ``'bed'``), ``sigma`` mm, optional ``setup``."""
        n = np.asarray(theta[0], dtype=float).shape[:1] if theta else (0,)
        zero = np.zeros(n) if values is None else values
        base = super().rows(*theta, values=zero, sigma=sigma, labels=labels)
        if surface is None or isinstance(surface, str):
            tags = (_check_surface_name(surface or DEFAULT_SURFACE, "surface"),) * len(base)
        else:
            tags = tuple(surface)
            if len(tags) != len(base):
                raise MeasurementError(f"surface: expected one name per probe row ({len(base)}), got {len(tags)}")
            for t in dict.fromkeys(tags):
                _check_surface_name(t, "surface")
        if np.any(base.values != 0):
            raise MeasurementError("probe rows have no measured value (the contact is on the surface: 0)")
        return MeasurementRows(self, base.theta, base.values, base.sigma, base.labels, tags, setup)

    def from_table(self, table, family=None) -> MeasurementRows:
        """Probe rows of a CSV table (the driving columns of ``family``, default the rotary
        Delta's); a bad angle, sigma or surface cell is named with its row, line and column."""
        from .._family import to_library

        names = list(self.columns_for(family)) + (["sigma_mm"] if table.has("sigma_mm") else [])
        values = _table_values(table, names)
        theta = to_library(values[:, :3], family)
        sigma = values[:, -1] if table.has("sigma_mm") else None
        return self.rows(theta, sigma=sigma, labels=[table.where(r) for r in range(len(table))],
                         surface=self._surfaces(table))

    #: The firmware's form of a probe file: commanded Cartesian trigger positions (machine frame).
    commanded_columns: tuple[str, ...] = ("x_mm", "y_mm", "z_mm")

    def from_commanded_table(self, table, controller) -> MeasurementRows:
        """Probe rows from the firmware's form ``x_mm,y_mm,z_mm[,surface][,sigma_mm]``: the
        commanded trigger positions in ``controller``'s machine frame (``controller``: the
        :class:`~deltacomp.DeltaRobot` whose kinematics the firmware ran), turned into driving
        angles by its inverse kinematics. A position it cannot reach is named with its row."""
        names = list(self.commanded_columns) + (["sigma_mm"] if table.has("sigma_mm") else [])
        values = _table_values(table, names)
        from .._family import without_limits

        pts = controller.to_paper(values[:, :3])
        # a trigger below the nominal bed (a linear Delta's bed limit) is where the probe was
        theta = without_limits(controller).inverse(pts, unreachable="nan")
        bad = np.flatnonzero(~np.isfinite(theta).all(-1))
        if bad.size:
            parts = [f"{table.where(int(r))}: ({', '.join(f'{v:.6g}' for v in values[r, :3])}) mm"
                     for r in bad[:_MAX_LISTED]]
            raise MeasurementError(
                f"{bad.size} of {len(table)} commanded probe position(s) that the controller's kinematics "
                "cannot reach (x_mm, y_mm, z_mm in its machine frame):\n  " + "\n  ".join(parts))
        sigma = values[:, -1] if table.has("sigma_mm") else None
        return self.rows(theta, sigma=sigma, labels=[table.where(r) for r in range(len(table))],
                         surface=self._surfaces(table))

    def _surfaces(self, table) -> Sequence[str] | None:
        """The ``surface`` column (None without one); bad names are listed with their rows."""
        surface: Sequence[str] | None = None
        if table.has("surface"):
            ci = table.columns.index("surface")
            surface = [row[ci].strip() for row in table.rows]
            bad = [r for r, s in enumerate(surface) if not _NAME.match(s)]
            if bad:
                parts = [f"{table.where(r)}: surface={surface[r]!r}" for r in bad[:_MAX_LISTED]]
                raise MeasurementError(
                    f"{len(bad)} of {len(table)} probe row(s) with a bad surface name (a letter, then "
                    "letters, digits, '_' or '-'; at most 64)" + (f" (first {_MAX_LISTED} listed)"
                                                                  if len(bad) > _MAX_LISTED else "")
                    + ":\n  " + "\n  ".join(parts))
        return surface

    # ------------------------------------------------------------------ the kind's own parameters
    def _layout(self, rows: MeasurementRows) -> _Layout:
        setup: ProbeSetup = rows.options or _DEFAULT_SETUP
        tags = rows.tags or self.default_tags(len(rows))
        offsets = dict(setup.surface_offsets)
        present = list(dict.fromkeys(tags))
        missing = [s for s in offsets if s not in present]
        if missing:
            raise ParameterError(
                f"surface offset {', '.join(missing)}: no probe row on that surface (surfaces of the "
                f"rows: {', '.join(present) or 'none'})")
        groups = [setup.reference if t in offsets else t for t in tags]
        surfaces = tuple(dict.fromkeys(([setup.reference] if setup.reference in groups else []) + groups))
        index = {s: k for k, s in enumerate(surfaces)}
        names: list[tuple[str, str]] = [("probe_offset", "mm")] if setup.fit_probe_offset else []
        for s in surfaces:
            names += [(f"surface_{s}_height", "mm"), (f"surface_{s}_tilt_x", "rad"), (f"surface_{s}_tilt_z", "rad")]
        return _Layout(tuple(names), surfaces, np.array([index[g] for g in groups], dtype=np.int64),
                       np.array([offsets.get(t, 0.0) for t in tags], dtype=float), int(setup.fit_probe_offset))

    def nuisance(self, rows: MeasurementRows) -> tuple[tuple[str, str], ...]:
        return self._layout(rows).names

    def held_nuisance(self, rows: MeasurementRows) -> tuple[str, ...]:
        """The kind's own parameters held at their start values: every surface's tilts (0 rad)
        when the setup assumes level surfaces (:attr:`ProbeSetup.level`), else none."""
        setup: ProbeSetup = rows.options or _DEFAULT_SETUP
        if not setup.level:
            return ()
        return tuple(f"surface_{s}_tilt_{a}" for s in self._layout(rows).surfaces for a in "xz")

    def _unpack(self, rows: MeasurementRows, p: NDArray[np.float64]):
        lay = self._layout(rows)
        setup: ProbeSetup = rows.options or _DEFAULT_SETUP
        o = p[0] if setup.fit_probe_offset else setup.probe_offset_mm
        planes = p[lay.first:].reshape(-1, 3)  # (surfaces, 3): height, tilt_x, tilt_z
        g = lay.group
        return lay, o, planes[g, 0] + lay.offset, np.tan(planes[g, 1]), np.tan(planes[g, 2])

    def nuisance_start(self, rows: MeasurementRows, tool: NDArray[np.float64]) -> NDArray[np.float64]:
        """Heights: the mean probe-tip height of each surface's rows on the start robot (less
        their known offsets); tilts 0; the probe offset its set value."""
        lay = self._layout(rows)
        setup: ProbeSetup = rows.options or _DEFAULT_SETUP
        y = tool[0][:, 1] - setup.probe_offset_mm - lay.offset
        ok = np.isfinite(y)
        k = len(lay.surfaces)
        cnt = np.bincount(lay.group[ok], minlength=k)
        h = np.bincount(lay.group[ok], weights=y[ok], minlength=k) / np.maximum(cnt, 1)
        planes = np.stack([h, np.zeros(k), np.zeros(k)], axis=1).ravel()
        return np.concatenate([[setup.probe_offset_mm] if setup.fit_probe_offset else [], planes])

    def predict(self, tool: NDArray[np.float64], frame) -> NDArray[np.float64]:
        raise ParameterError("probe rows are predicted with their surfaces' parameters (predict_rows); "
                             "simulate them with simulate_probe")

    def jacobian(self, tool, dtool, frame):
        raise ParameterError("probe rows are differentiated with their surfaces' parameters (jacobian_rows)")

    def predict_rows(self, rows, tool, frame, p):
        _, o, h, a, b = self._unpack(rows, p)
        x, y, z = tool[0][:, 0], tool[0][:, 1], tool[0][:, 2]
        return ((y - o - h - a * x - b * z) / np.sqrt(1.0 + a * a + b * b))[:, None]

    def jacobian_rows(self, rows, tool, dtool, frame, p):
        lay, o, h, a, b = self._unpack(rows, p)
        x, y, z = tool[0][:, 0], tool[0][:, 1], tool[0][:, 2]
        s = np.sqrt(1.0 + a * a + b * b)
        f = y - o - h - a * x - b * z
        normal = np.stack([-a, np.ones_like(a), -b], axis=-1) / s[:, None]
        Je = np.einsum("nk,nkq->nq", normal, dtool[0])[:, None, :]
        n = len(x)
        Jn = np.zeros((n, len(lay.names)))
        rows_i = np.arange(n)
        col = lay.first + 3 * lay.group
        if lay.first:
            Jn[:, 0] = -1.0 / s
        Jn[rows_i, col] = -1.0 / s
        # d/d tilt = d/d tan(tilt) * (1 + tan^2)
        Jn[rows_i, col + 1] = (-x / s - f * a / s**3) * (1.0 + a * a)
        Jn[rows_i, col + 2] = (-z / s - f * b / s**3) * (1.0 + b * b)
        return Je, None, Jn[:, None, :]

    # ------------------------------------------------------------------ checks and generic rows
    def deviation(self, rows: MeasurementRows, tool: NDArray[np.float64], frame) -> NDArray[np.float64]:
        """Distance of each contact from its surface at the start: the plane at the mean height of
        the surface's contacts."""
        p = self.nuisance_start(rows, tool)
        return np.abs(self.predict_rows(rows, tool, None, p)[:, 0])

    def generic_rows(self, robot, rows: MeasurementRows, theta) -> MeasurementRows:
        """As many contacts as ``theta`` has poses, spread uniformly over discs at the heights of
        ``rows``' surfaces (the radius of their farthest contact), reached by ``robot``."""
        from .._family import without_limits

        robot = without_limits(robot)  # contacts near or below a linear Delta's nominal bed
        n = len(theta[0])
        setup: ProbeSetup = rows.options or _DEFAULT_SETUP
        T = robot.forward(rows.theta[0], unreachable="nan")
        radius = max(float(np.nanmax(np.hypot(T[:, 0], T[:, 2]))) if len(T) else 0.0, 1.0)
        tags = list(dict.fromkeys(rows.tags or self.default_tags(len(rows))))
        tag_of = np.array(rows.tags or self.default_tags(len(rows)))
        rng = np.random.default_rng(12345)
        pick = np.arange(n) % len(tags)
        heights = np.array([np.nanmean(T[tag_of == t, 1]) for t in tags])
        r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
        phi = rng.uniform(0.0, 2.0 * np.pi, n)
        pts = np.stack([r * np.cos(phi), heights[pick], r * np.sin(phi)], axis=-1)
        th = robot.inverse(pts, unreachable="nan")
        ok = np.isfinite(th).all(-1)
        return self.rows(th[ok], surface=[tags[k] for k in pick[ok]], setup=setup)


PROBE = ProbeKind()
