"""Workspace maps in the paper's frame: the reachable workspace on a grid of slices, the
conditioning map, and accuracy maps (a percentile of the error over sampled robots at each grid
point).

Grid specification
------------------
A grid is written as comma-separated ``key=value`` items (:meth:`GridSpec.parse`)::

    plane=xz,y_mm=-500,x_mm=-150:150:31,z_mm=-150:150:31

* ``x_mm``, ``y_mm``, ``z_mm``: one value, or ``start:stop:count`` -- ``count`` evenly spaced
  values from ``start`` to ``stop`` inclusive (mm, the paper's frame: Y up, the robot works at
  negative y). Every axis must be given.
* ``plane``: the two axes of each map, the first one horizontal (``xz``, ``zx``, ``xy``, ``yx``,
  ``yz``, ``zy``). The third axis enumerates the slices, so ``y_mm=-560:-440:3`` gives three
  slices. ``plane`` may be left out when exactly one axis has a single value.

Points are ordered slice, then the plane's vertical axis, then its horizontal axis: arrays have
shape ``(n_slices, n_vertical, n_horizontal, ...)``, which is what ``imshow`` expects per slice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .exceptions import DeltaCompError
from .geometry import DeltaRobot
from .kinematics import REASONS, conditioning, solve_inverse

__all__ = [
    "GridSpec",
    "WorkspaceMap",
    "AccuracyMap",
    "workspace_map",
    "accuracy_map",
    "MAX_GRID_POINTS",
]

AXES = ("x", "y", "z")
#: Largest grid accepted (points).
MAX_GRID_POINTS = 4_000_000


def _parse_range(item: str, text: str) -> tuple[float, float, int]:
    parts = text.split(":")
    if len(parts) not in (1, 3):
        raise DeltaCompError(
            f"grid spec item {item!r}: expected a number or start:stop:count (mm), e.g. -150:150:31")
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        raise DeltaCompError(
            f"grid spec item {item!r}: expected a number or start:stop:count (mm), e.g. -150:150:31"
        ) from None
    if len(vals) == 1:
        rng = (vals[0], vals[0], 1)
    else:
        if not vals[2].is_integer() or vals[2] < 1:
            raise DeltaCompError(f"grid spec item {item!r}: the count {parts[2]!r} must be a whole "
                                 f"number >= 1")
        rng = (vals[0], vals[1], int(vals[2]))
    if not all(math.isfinite(v) for v in rng[:2]):
        raise DeltaCompError(f"grid spec item {item!r}: values must be finite")
    if rng[2] == 1 and rng[0] != rng[1]:
        raise DeltaCompError(f"grid spec item {item!r}: a count of 1 needs start == stop")
    if rng[2] > 1 and rng[0] == rng[1]:
        raise DeltaCompError(f"grid spec item {item!r}: start == stop with a count of {rng[2]}")
    return rng


@dataclass(frozen=True)
class GridSpec:
    """A grid of points in the paper's frame (see the module docstring).

    Attributes
    ----------
    plane : str
        Two distinct letters of ``'xyz'``: horizontal then vertical axis of each map.
    x_mm, y_mm, z_mm : tuple (start, stop, count)
    """

    plane: str
    x_mm: tuple[float, float, int]
    y_mm: tuple[float, float, int]
    z_mm: tuple[float, float, int]

    def __post_init__(self) -> None:
        if len(self.plane) != 2 or set(self.plane) - set(AXES) or self.plane[0] == self.plane[1]:
            raise DeltaCompError(f"grid plane: expected two different axes of x, y, z such as 'xz', "
                                 f"got {self.plane!r}")
        for ax in AXES:
            r = getattr(self, f"{ax}_mm")
            object.__setattr__(self, f"{ax}_mm", (float(r[0]), float(r[1]), int(r[2])))
        if self.n_points > MAX_GRID_POINTS:
            raise DeltaCompError(f"grid: {self.n_points} points is more than {MAX_GRID_POINTS}")

    @classmethod
    def parse(cls, text: str) -> "GridSpec":
        """Parse ``'plane=xz,y_mm=-500,x_mm=-150:150:31,z_mm=-150:150:31'``."""
        items: dict[str, str] = {}
        for raw in str(text).split(","):
            item = raw.strip()
            if not item:
                continue
            if "=" not in item:
                raise DeltaCompError(f"grid spec item {item!r}: expected key=value "
                                     f"(keys plane, x_mm, y_mm, z_mm)")
            k, v = (s.strip() for s in item.split("=", 1))
            if k not in ("plane", "x_mm", "y_mm", "z_mm"):
                raise DeltaCompError(f"grid spec item {item!r}: unknown key {k!r}; valid: plane, x_mm, "
                                     f"y_mm, z_mm")
            if k in items:
                raise DeltaCompError(f"grid spec: {k!r} given twice")
            items[k] = v
        missing = [f"{a}_mm" for a in AXES if f"{a}_mm" not in items]
        if missing:
            raise DeltaCompError(f"grid spec {text!r}: missing {missing}; e.g. "
                                 f"plane=xz,y_mm=-500,x_mm=-150:150:31,z_mm=-150:150:31")
        ranges = {a: _parse_range(f"{a}_mm={items[f'{a}_mm']}", items[f"{a}_mm"]) for a in AXES}
        plane = items.get("plane")
        if plane is None:
            single = [a for a in AXES if ranges[a][2] == 1]
            if len(single) != 1:
                raise DeltaCompError(f"grid spec {text!r}: give plane=.. (it can be left out only when "
                                     f"exactly one axis has a single value)")
            plane = "".join(a for a in AXES if a != single[0])
        return cls(plane=plane.lower(), x_mm=ranges["x"], y_mm=ranges["y"], z_mm=ranges["z"])

    def __str__(self) -> str:
        def r(t):
            return f"{t[0]:g}" if t[2] == 1 else f"{t[0]:g}:{t[1]:g}:{t[2]}"

        return f"plane={self.plane},x_mm={r(self.x_mm)},y_mm={r(self.y_mm)},z_mm={r(self.z_mm)}"

    @property
    def slice_axis(self) -> str:
        return next(a for a in AXES if a not in self.plane)

    def values(self, axis: str) -> NDArray[np.float64]:
        a, b, n = getattr(self, f"{axis}_mm")
        return np.linspace(a, b, n)

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(n_slices, n_vertical, n_horizontal)``."""
        h, v = self.plane
        return (getattr(self, f"{self.slice_axis}_mm")[2], getattr(self, f"{v}_mm")[2],
                getattr(self, f"{h}_mm")[2])

    @property
    def n_points(self) -> int:
        return int(np.prod(self.shape))

    def points(self) -> NDArray[np.float64]:
        """Grid points ``(n_slices, n_vertical, n_horizontal, 3)`` mm."""
        h, v = self.plane
        s = self.slice_axis
        S, V, H = np.meshgrid(self.values(s), self.values(v), self.values(h), indexing="ij")
        out = np.empty(S.shape + (3,))
        for name, arr in ((s, S), (v, V), (h, H)):
            out[..., AXES.index(name)] = arr
        return out

    def cell_area_mm2(self) -> float:
        """Area of one grid cell in the plane (mm^2; 0 along a single-valued axis)."""
        area = 1.0
        for a in self.plane:
            lo, hi, n = getattr(self, f"{a}_mm")
            area *= abs(hi - lo) / (n - 1) if n > 1 else 0.0
        return area


@dataclass(frozen=True, eq=False)
class WorkspaceMap:
    """Reachability and conditioning of the nominal robot on a grid.

    Attributes
    ----------
    grid : GridSpec
    points : ndarray, (S, V, H, 3), mm
    reachable : ndarray of bool, (S, V, H)
    reason : ndarray of int, (S, V, H, 3)
        Per-chain reason codes (:data:`deltacomp.kinematics.REASONS`).
    theta : ndarray, (S, V, H, 3), rad
        Commanded angles (NaN where unreachable).
    cond, sigma_min, sigma_max, parallel, serial : ndarray, (S, V, H)
        :func:`deltacomp.kinematics.conditioning` at reachable points, NaN elsewhere.
    """

    grid: GridSpec
    points: NDArray[np.float64]
    reachable: NDArray[np.bool_]
    reason: NDArray[np.int8]
    theta: NDArray[np.float64]
    cond: NDArray[np.float64]
    sigma_min: NDArray[np.float64]
    sigma_max: NDArray[np.float64]
    parallel: NDArray[np.float64]
    serial: NDArray[np.float64]

    def reachable_area_mm2(self) -> NDArray[np.float64]:
        """Reachable area per slice (grid cells times cell area), ``(S,)`` mm^2."""
        return self.reachable.sum(axis=(1, 2)) * self.grid.cell_area_mm2()

    def summary(self) -> dict[str, Any]:
        s = self.grid.slice_axis
        vals = self.grid.values(s)
        out = {"grid": str(self.grid), "points": int(self.reachable.size),
               "reachable": int(self.reachable.sum()),
               "reachable_fraction": float(self.reachable.mean()),
               "cell_area_mm2": self.grid.cell_area_mm2(), "slices": []}
        for k in range(self.reachable.shape[0]):
            ok = self.reachable[k]
            c = self.cond[k][ok]
            fin = c[np.isfinite(c)]
            out["slices"].append({
                f"{s}_mm": float(vals[k]), "reachable": int(ok.sum()),
                "reachable_area_mm2": float(self.reachable_area_mm2()[k]),
                "cond_min": float(fin.min()) if fin.size else None,
                "cond_median": float(np.median(fin)) if fin.size else None,
                "cond_max": float(fin.max()) if fin.size else None,
            })
        counts = {REASONS[c]: int((self.reason == c).any(axis=-1).sum()) for c in sorted(REASONS) if c}
        out["unreachable_by_reason"] = counts
        return out


def workspace_map(robot: DeltaRobot, grid: GridSpec | str) -> WorkspaceMap:
    """Reachable workspace and conditioning of ``robot`` (its nominal geometry) on ``grid``."""
    g = GridSpec.parse(grid) if isinstance(grid, str) else grid
    pts = g.points()
    ch = robot.nominal().chains()
    inv = solve_inverse(pts, ch)
    ok = inv.reachable
    shape = ok.shape
    cond = {k: np.full(shape, np.nan) for k in ("cond", "sigma_min", "sigma_max", "parallel", "serial")}
    if ok.any():
        c = conditioning(pts[ok], inv.theta[ok], ch)
        for k in cond:
            cond[k][ok] = getattr(c, k)
    return WorkspaceMap(grid=g, points=pts, reachable=ok, reason=inv.reason, theta=inv.theta, **cond)


@dataclass(frozen=True, eq=False)
class AccuracyMap:
    """Monte Carlo accuracy on a grid: :class:`~deltacomp.tolerance.MonteCarloResult` of the
    reachable grid points, and helpers to put its per-point values back on the grid.

    Attributes
    ----------
    workspace : WorkspaceMap
    result : MonteCarloResult
        Its points are ``workspace.points[workspace.reachable]`` in grid order.
    """

    workspace: WorkspaceMap
    result: Any

    def on_grid(self, values: NDArray) -> NDArray[np.float64]:
        """Per-point values ``(M, ...)`` of the reachable points as a grid ``(S, V, H, ...)``
        with NaN at unreachable points."""
        v = np.asarray(values, dtype=float)
        out = np.full(self.workspace.reachable.shape + v.shape[1:], np.nan)
        out[self.workspace.reachable] = v
        return out

    def percentile_map(self, percentile: float = 95.0, quantity: str = "length") -> NDArray[np.float64]:
        """The ``percentile`` of ``quantity`` (``'length'``, ``'dx'``, ...) on the grid, mm."""
        from .tolerance import QUANTITIES

        r = self.result
        if percentile not in r.percentile_levels:
            raise DeltaCompError(f"percentile {percentile} was not computed; have {list(r.percentile_levels)}")
        if quantity not in QUANTITIES:
            raise DeltaCompError(f"quantity: expected one of {list(QUANTITIES)}, got {quantity!r}")
        return self.on_grid(r.percentiles[:, QUANTITIES.index(quantity), r.percentile_levels.index(percentile)])


def accuracy_map(robot: DeltaRobot, tolerances, grid: GridSpec | str, n_samples: int, **mc_options) -> AccuracyMap:
    """Accuracy map: :func:`deltacomp.tolerance.run_monte_carlo` at every reachable grid point.

    Raises :class:`~deltacomp.DeltaCompError` if no grid point is reachable.
    """
    from .tolerance import run_monte_carlo

    ws = workspace_map(robot, grid)
    if not ws.reachable.any():
        raise DeltaCompError(f"grid {ws.grid}: no grid point is reachable by the robot "
                             f"({ws.reachable.size} points tried)")
    res = run_monte_carlo(robot, tolerances, ws.points[ws.reachable], n_samples, **mc_options)
    return AccuracyMap(workspace=ws, result=res)
