"""Tolerance analysis: distributions of the error sources, Monte Carlo over many sampled robots
with the exact error model, kinematic reliability and each source's share of the variance.

The tolerance file
------------------
A TOML file with one table ``[tolerances]`` whose keys are the error keys of the robot file
(:data:`TOLERANCE_KEYS`: ``dr1_mm, dr2_mm, da_mm, dc_mm, dalpha_rad, dtheta_rad, Re_mm, rho_mm,
dd_mm``), in the same units. A source that is not listed has no error. Each value is

* a number ``h`` (or a list of three, one per chain): uniform within ``+-h``, drawn
  independently for each chain;
* a table with ``dist`` and its parameters, each one number (all chains) or a list of three:

  ============  =========================================  ==========================
  ``dist``      parameters                                 distribution
  ============  =========================================  ==========================
  uniform       ``half_width``, ``mean`` (0)               ``mean +- half_width``
  normal        ``sigma``, ``mean`` (0)                    Gaussian
  truncnormal   ``sigma``, ``half_width``, ``mean`` (0)    Gaussian cut at ``mean +- half_width``
  triangular    ``half_width``, ``mean`` (0)               symmetric triangle on ``mean +- half_width``
  fixed         ``value``                                  always ``value``
  clearance     ``radius``, ``position`` ("contact")       joint clearance, see below
                                                           (``Re_mm`` and ``rho_mm`` only)
  ============  =========================================  ==========================

Example (``examples/tolerances.toml``)::

    [tolerances]
    da_mm = 0.02                                   # uniform +-0.02 mm, each chain independently
    dtheta_rad = 0.001
    Re_mm = { dist = "normal", sigma = 0.005 }
    rho_mm = { dist = "uniform", half_width = [0.01, 0.01, 0.02] }   # per chain
    dd_mm = { dist = "fixed", value = 0.0 }

Joint clearances
----------------
With any distribution but ``clearance``, ``Re`` and ``rho`` are the paper's *equivalent
lengths* (eqs. 9 and 12): ``Re_i`` lengthens the driving arm and ``rho_i`` the driven arm of
chain i. ``dist = "clearance"`` instead displaces the joint centre by a vector ``delta`` of
random direction within the clearance radius: on the clearance circle or sphere
(``position = "contact"``, the pin or ball pressed against its bore) or uniformly inside it
(``position = "uniform"``). The displacement is drawn once per sampled robot and joint, and is
fixed in the frame of the part that carries the bore.

* **Revolute joint** ``A_i`` (motor, fixed platform - driving arm; the joint the paper considers,
  section 3.2): the planar clearance model of Figure 3 lets the arm's pivot move in the plane
  of the chain, ``delta = e (cos phi, sin phi)`` along the chain's radial direction ``e_r`` and
  the vertical ``Y``. The whole driving arm translates with its pivot, so the elbow ``B_i`` and
  with it the centre ``S_i`` of the driven-arm sphere (see :mod:`deltacomp.kinematics`) move by
  ``delta``. In the robot's effective parameters this is exactly ``r1_i += delta_r`` and a
  per-chain tool offset ``D_i -= delta_y``. The paper's equivalent length is the special case
  ``delta`` along the arm, ``phi = -theta_i1``: ``Delta a_i = e``.
* **Spherical joints** of driven arm i (section 3.4, eq. 11): the ball centre ``O'`` sits at
  ``O + delta``, ``delta = rho (sin b cos a, sin b sin a, cos b)`` in three dimensions. Lumped at
  the platform end (the moving platform only translates, so ``delta`` is fixed in the global
  frame), the loop constraint ``|C_i + delta - B_i| = c_i`` reads ``|T - (S_i - delta)| = c_i``:
  the sphere centre moves by ``-delta``. Its radial and vertical parts are exactly
  ``r2_i += delta_r`` and ``D_i += delta_y``; the tangential part ``delta_t`` (along
  ``e_t = (sin alpha_i, 0, cos alpha_i)``) is represented exactly, pose by pose, by rotating the
  chain by ``psi = atan2(delta_t, x_l)`` and lengthening its radial offset
  ``x_l = r1 - r2 + a cos(theta_i1 + dtheta_i)`` to ``hypot(x_l, delta_t)``. The paper's
  equivalent length is the case ``delta`` along the driven arm: ``Delta c_i = rho``.

To first order only the component of ``delta`` along the driven arm ``u_i`` changes the loop:
``dT = J_P^-1 [2 u_i . dS_i]`` (the linear model of :mod:`deltacomp.error_models`), which is what
:func:`linear_prediction` uses. Random directions give per-component variances ``R^2/2``
(circle), ``R^2/4`` (disk), ``R^2/3`` (sphere) and ``R^2/5`` (ball).

Monte Carlo
-----------
:func:`run_monte_carlo` samples ``N`` robots (the robot's nominal geometry, its own errors as a
systematic offset, plus draws from the tolerances), drives each with the *nominal* inverse of the
points (computed once per point) and evaluates the exact error
``actual.forward(nominal.inverse(P)) - P`` with the public batched kinematics. Robots are drawn in
fixed blocks of :data:`BLOCK_SIZE`; block ``b`` draws from
``np.random.SeedSequence(seed, spawn_key=(b,))`` (the ``b``-th child of ``SeedSequence(seed)``),
and every floating-point statistic is merged block by block in block order, so the result is
bitwise the same for any chunk size, number of workers or scheduler. Each sampled robot draws a
fixed layout of 75 uniforms (3 per source and chain) whatever the tolerances, so two tolerance
designs run with the same seed share their random numbers (common random numbers).

Near a parallel (type-II) singularity the exact error is ill-posed (a sampled robot's error jumps
to hundreds of mm). A robot-point is *near singular* if the sampled robot's reached pose
amplifies driven-arm length errors by more than ``max_amplification`` (mm/mm,
``kinematics.amplification(reached, theta, sampled_chains).length``, ``theta`` the commanded
angles) or if its forward kinematics refused the pose (reason 4). Such robot-points are counted
(``n_singular``) and, like robots that cannot reach the pose (``n_failed``), left out of every
error statistic and the shares and counted outside the spec. The amplification is evaluated only
where a cheap bound cannot exclude it (see :func:`_amplification_radius`), so it costs almost
nothing away from the singular surfaces.

Statistics are streamed (see :mod:`deltacomp.streaming`): exact mergeable moments, the exact
maximum, and a log-binned histogram whose percentiles are within ``2**-m`` (relative) of the exact
sample percentiles (``m = 10``, 0.1 %, unless there are very many points; the achieved bound is
:attr:`MonteCarloResult.percentile_relative_accuracy`). Memory is bounded by the chunk size and
the histogram budget, not by ``N``.

Shares of the variance: first-order Sobol indices ``Var(E[dP_q | source]) / Var(dP_q)`` per
source and chain, estimated from the first ``sobol_samples`` robots with the given-data (binning)
estimator: the source's own uniforms are cut into equal-probability bins (64 for one uniform,
16 x 16 for two, 8 x 8 x 8 for three), the between-bin variance is bias-corrected as in a
one-way ANOVA, and divided by the fraction of the source's variance the binning retains (exact
for a response linear in the source). ``share_total`` is the index of the error vector
(``sum_q Var(E[dP_q|s]) / sum_q Var(dP_q)``), pooled over all points. The linear model's exact
decomposition is reported beside it as the check.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .error_models import inv3, parameter_jacobian
from .exceptions import DeltaCompError, ParameterError, RobotFileError
from .geometry import ERROR_SOURCES, PER_CHAIN_SOURCES, SOURCE_UNITS, ChainArrays, DeltaRobot
from .kinematics import (
    DEFAULT_MAX_AMPLIFICATION,
    amplification,
    as_batch3,
    loop_vectors,
    solve_forward,
    solve_inverse,
)
from .streaming import LogHistogram, Progress, block_moments, clopper_pearson, combine_moments, merge_moments

__all__ = [
    "DISTRIBUTIONS",
    "TOLERANCE_KEYS",
    "BLOCK_SIZE",
    "QUANTITIES",
    "SourceTolerance",
    "Tolerances",
    "InputGroup",
    "RobotSample",
    "sample_robots",
    "sample_chains",
    "LinearPrediction",
    "linear_prediction",
    "Reliability",
    "SourceShares",
    "MonteCarloResult",
    "run_monte_carlo",
    "load_tolerances",
]

#: Distributions of the tolerance file and their parameters (required, optional).
DISTRIBUTIONS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "uniform": (("half_width",), ("mean",)),
    "normal": (("sigma",), ("mean",)),
    "truncnormal": (("sigma", "half_width"), ("mean",)),
    "triangular": (("half_width",), ("mean",)),
    "fixed": (("value",), ()),
    "clearance": (("radius",), ("position",)),
}
#: Sources that may use ``dist = "clearance"``.
CLEARANCE_SOURCES = ("Re", "rho")
CLEARANCE_POSITIONS = ("contact", "uniform")
#: Keys of the ``[tolerances]`` table (the robot file's error keys).
TOLERANCE_KEYS: tuple[str, ...] = tuple(f"{s}_{SOURCE_UNITS[s]}" for s in ERROR_SOURCES)
_KEY_TO_SOURCE = {f"{s}_{SOURCE_UNITS[s]}": s for s in ERROR_SOURCES}
#: Robots per sample block (the unit of seeding and of ordered merging).
BLOCK_SIZE = 2048
#: Uniforms drawn per robot, source and chain (the fixed layout).
_DIMS_PER_GROUP = 3
#: Quantities of the statistics: signed errors per direction and the error length, mm.
QUANTITIES: tuple[str, ...] = ("dx", "dy", "dz", "length")
_SOBOL_BINS_PER_DIM = {1: 64, 2: 16, 3: 8}
_LENGTH_SOURCES = {"r1": ("dr1",), "r2": ("dr2",), "a": ("da", "Re"), "c": ("dc", "rho"), "d": ("dd",)}


# =========================================================================== the file
def _values(name: str, value: Any, n: int, *, positive: bool) -> tuple[float, ...]:
    """One number or a list of ``n`` (per chain) as a tuple of ``n`` finite floats."""
    if isinstance(value, bool) or not isinstance(value, (int, float, list, tuple, np.ndarray,
                                                         np.floating, np.integer)):
        raise ParameterError(f"{name}: expected a number{' or a list of 3 numbers' if n == 3 else ''}, "
                             f"got {value!r}")
    if isinstance(value, (list, tuple, np.ndarray)):
        vals = list(value)
        if len(vals) != n:
            raise ParameterError(
                f"{name}: expected one number{' or a list of 3 (one per chain)' if n == 3 else ' (dd is one value for the robot)'}, "
                f"got a list of {len(vals)}")
    else:
        vals = [value] * n
    out = []
    for i, v in enumerate(vals):
        where = f"{name}" + (f", chain {i + 1}" if n == 3 and isinstance(value, (list, tuple)) else "")
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
            raise ParameterError(f"{where}: expected a number, got {v!r}")
        f = float(v)
        if not math.isfinite(f):
            raise ParameterError(f"{where}: {f} is not finite")
        if positive and not f > 0:
            raise ParameterError(f"{where}: must be positive, got {f}")
        out.append(f)
    return tuple(out)


def _truncnormal_var_factor(beta: NDArray[np.float64]) -> NDArray[np.float64]:
    """Var / sigma^2 of a normal truncated symmetrically at +-beta sigma."""
    from scipy.special import ndtr

    phi = np.exp(-0.5 * beta * beta) / math.sqrt(2 * math.pi)
    Z = 2 * ndtr(beta) - 1
    return 1 - 2 * beta * phi / Z


@dataclass(frozen=True)
class SourceTolerance:
    """Distribution of one error source (all its chains), mm or rad as the source's unit.

    Attributes
    ----------
    source : str
        One of :data:`deltacomp.geometry.ERROR_SOURCES`.
    dist : str
        One of :data:`DISTRIBUTIONS`.
    mean : tuple of float
        Centre per chain (the value for ``fixed``; 0 for ``clearance``).
    half_width, sigma, radius : tuple of float or None
        The distribution's width parameters per chain (``None`` when not used).
    position : str
        ``'contact'`` or ``'uniform'`` (``clearance`` only).

    Tuples have 3 entries (one per chain), 1 for ``dd``.
    """

    source: str
    dist: str = "fixed"
    mean: tuple[float, ...] = ()
    half_width: tuple[float, ...] | None = None
    sigma: tuple[float, ...] | None = None
    radius: tuple[float, ...] | None = None
    position: str = "contact"

    def __post_init__(self) -> None:
        if self.source not in ERROR_SOURCES:
            raise ParameterError(f"unknown error source {self.source!r}; valid: {list(ERROR_SOURCES)}")
        if self.dist not in DISTRIBUTIONS:
            raise ParameterError(f"{self.key}: unknown distribution {self.dist!r}; valid: {list(DISTRIBUTIONS)}")
        n = self.n_chains
        if self.dist == "clearance":
            if self.source not in CLEARANCE_SOURCES:
                raise ParameterError(f"{self.key}: dist 'clearance' is only for the joint clearances "
                                     f"{[f'{s}_mm' for s in CLEARANCE_SOURCES]}")
            if self.position not in CLEARANCE_POSITIONS:
                raise ParameterError(f"{self.key}: position must be one of {list(CLEARANCE_POSITIONS)}, "
                                     f"got {self.position!r}")
        need, _ = DISTRIBUTIONS[self.dist]
        for p in ("half_width", "sigma", "radius"):
            v = getattr(self, p)
            if p in need:
                if v is None:
                    raise ParameterError(f"{self.key}: dist {self.dist!r} needs {p!r}")
                object.__setattr__(self, p, _values(f"{self.key} {p}", v, n, positive=True))
            elif v is not None:
                raise ParameterError(f"{self.key}: dist {self.dist!r} takes no {p!r}")
        mean = self.mean if (self.mean != () and self.mean is not None) else 0.0
        if self.dist == "clearance" and np.any(np.asarray(mean, dtype=float) != 0):
            raise ParameterError(f"{self.key}: dist 'clearance' has no mean")
        object.__setattr__(self, "mean", _values(f"{self.key} {'value' if self.dist == 'fixed' else 'mean'}",
                                                 mean, n, positive=False))

    @property
    def key(self) -> str:
        """The file key, e.g. ``'da_mm'``."""
        return f"{self.source}_{SOURCE_UNITS.get(self.source, '?')}"

    @property
    def unit(self) -> str:
        return SOURCE_UNITS[self.source]

    @property
    def n_chains(self) -> int:
        return 1 if self.source == "dd" else 3

    @property
    def is_clearance(self) -> bool:
        return self.dist == "clearance"

    @property
    def dims(self) -> int:
        """Uniforms used per chain (0 for ``fixed``)."""
        if self.dist == "fixed":
            return 0
        if self.dist == "clearance":
            planar = self.source == "Re"
            return (1 if planar else 2) + (self.position == "uniform")
        return 1

    @property
    def vector_dim(self) -> int:
        """Components of one draw: 1 (a scalar error) or 2 / 3 (a joint displacement)."""
        if self.dist != "clearance":
            return 1
        return 2 if self.source == "Re" else 3

    def component_variance(self) -> NDArray[np.float64]:
        """Variance of each component of one draw, per chain ``(n_chains,)`` (mm^2 or rad^2)."""
        if self.dist == "fixed":
            return np.zeros(self.n_chains)
        if self.dist == "uniform":
            return np.asarray(self.half_width) ** 2 / 3
        if self.dist == "normal":
            return np.asarray(self.sigma) ** 2
        if self.dist == "truncnormal":
            s = np.asarray(self.sigma)
            return s * s * _truncnormal_var_factor(np.asarray(self.half_width) / s)
        if self.dist == "triangular":
            return np.asarray(self.half_width) ** 2 / 6
        R2 = np.asarray(self.radius) ** 2
        k = self.vector_dim
        return R2 / k if self.position == "contact" else R2 / (k + 2)

    def std(self) -> NDArray[np.float64]:
        """Standard deviation per chain of one component (mm or rad)."""
        return np.sqrt(self.component_variance())

    def bound(self) -> NDArray[np.float64]:
        """Largest ``|value|`` a draw can take per chain (6 sigma for the normal)."""
        m = np.abs(np.asarray(self.mean))
        if self.dist in ("uniform", "triangular", "truncnormal"):
            return m + np.asarray(self.half_width)
        if self.dist == "normal":
            return m + 6 * np.asarray(self.sigma)
        if self.dist == "clearance":
            return np.asarray(self.radius)
        return m

    def transform(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Draws from uniforms ``u (..., n_chains, dims)`` in (0, 1).

        Returns ``(..., n_chains)`` for scalar sources and ``(..., n_chains, vector_dim)`` for
        clearance displacements (components: radial, vertical[, tangential], mm).
        """
        from scipy.special import ndtr, ndtri

        mean = np.asarray(self.mean)
        if self.dist == "fixed":
            return np.broadcast_to(mean, u.shape[:-1]).copy()
        u0 = u[..., 0]
        if self.dist == "uniform":
            return mean + np.asarray(self.half_width) * (2.0 * u0 - 1.0)
        if self.dist == "normal":
            return mean + np.asarray(self.sigma) * ndtri(u0)
        if self.dist == "truncnormal":
            s = np.asarray(self.sigma)
            beta = np.asarray(self.half_width) / s
            lo = ndtr(-beta)
            x = ndtri(lo + u0 * (1.0 - 2.0 * lo))
            return mean + s * np.clip(x, -beta, beta)
        if self.dist == "triangular":
            h = np.asarray(self.half_width)
            t = np.where(u0 < 0.5, np.sqrt(2.0 * u0) - 1.0, 1.0 - np.sqrt(2.0 * (1.0 - u0)))
            return mean + h * t
        R = np.asarray(self.radius)
        uniform = self.position == "uniform"
        if self.source == "Re":  # a circle in the chain's plane
            phi = 2.0 * np.pi * u0
            r = R * (np.sqrt(u[..., 1]) if uniform else 1.0)
            return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)
        z = 2.0 * u0 - 1.0  # a sphere: z uniform in [-1, 1] and an angle give a uniform direction
        phi = 2.0 * np.pi * u[..., 1]
        s = np.sqrt(np.maximum(1.0 - z * z, 0.0))
        r = R * (np.cbrt(u[..., 2]) if uniform else 1.0)
        return np.stack([r * s * np.cos(phi), r * s * np.sin(phi), r * z], axis=-1)

    def to_toml_value(self) -> Any:
        """The value of this source's key in a tolerance file."""
        one = lambda t: t[0] if len(set(t)) == 1 else list(t)  # noqa: E731
        if self.dist == "uniform" and not any(self.mean):
            return one(self.half_width)
        out: dict[str, Any] = {"dist": self.dist}
        if self.dist == "fixed":
            out["value"] = one(self.mean)
            return out
        for p in ("sigma", "half_width", "radius"):
            if getattr(self, p) is not None:
                out[p] = one(getattr(self, p))
        if self.dist == "clearance":
            out["position"] = self.position
        elif any(self.mean):
            out["mean"] = one(self.mean)
        return out

    def describe(self) -> str:
        """A short text such as ``'uniform +-0.02'``, ``'normal sigma 0.005'``."""
        one = lambda t: f"{t[0]:g}" if len(set(t)) == 1 else "[" + ", ".join(f"{v:g}" for v in t) + "]"  # noqa: E731
        if self.dist == "fixed":
            return f"fixed {one(self.mean)}"
        mean = f" mean {one(self.mean)}" if any(self.mean) else ""
        if self.dist in ("uniform", "triangular"):
            return f"{self.dist} +-{one(self.half_width)}{mean}"
        if self.dist == "normal":
            return f"normal sigma {one(self.sigma)}{mean}"
        if self.dist == "truncnormal":
            return f"truncnormal sigma {one(self.sigma)} cut +-{one(self.half_width)}{mean}"
        return f"clearance radius {one(self.radius)} ({self.position})"


def _fixed_zero(source: str) -> SourceTolerance:
    return SourceTolerance(source, "fixed", 0.0)


@dataclass(frozen=True)
class InputGroup:
    """One random input of a sampled robot: an error source of one chain (or ``dd``).

    Attributes
    ----------
    name : str
        ``'da_2'``, ``'dd'``.
    source : str
    chain : int
        1..3, or 0 for ``dd``.
    index : int
        Position 0..24 of the group in :meth:`ErrorParams.vector_names` order (also the group's
        slot in the fixed uniform layout).
    dims : int
        Uniforms the group uses (0: fixed).
    """

    name: str
    source: str
    chain: int
    index: int
    dims: int


@dataclass(frozen=True)
class Tolerances:
    """Tolerances of every error source (frozen); build with :meth:`from_toml` or directly.

    Each field is a :class:`SourceTolerance`; the constructor also accepts a number ``h`` or a
    list of three (uniform ``+-h``) or ``None`` (no error). Units are mm and rad.
    """

    dr1: SourceTolerance | Any = None
    dr2: SourceTolerance | Any = None
    da: SourceTolerance | Any = None
    dc: SourceTolerance | Any = None
    dalpha: SourceTolerance | Any = None
    dtheta: SourceTolerance | Any = None
    Re: SourceTolerance | Any = None
    rho: SourceTolerance | Any = None
    dd: SourceTolerance | Any = None
    source_file: str = field(default="<dict>", compare=False)

    def __post_init__(self) -> None:
        for s in ERROR_SOURCES:
            v = getattr(self, s)
            if v is None:
                v = _fixed_zero(s)
            elif not isinstance(v, SourceTolerance):
                v = SourceTolerance(s, "uniform", half_width=v)
            elif v.source != s:
                raise ParameterError(f"field {s!r} holds the tolerance of {v.source!r}")
            object.__setattr__(self, s, v)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def uniform(cls, half_width: float, *, sources: Sequence[str] = PER_CHAIN_SOURCES) -> "Tolerances":
        """Uniform ``+-half_width`` (mm or rad) on each of ``sources``, every chain."""
        return cls(**{s: half_width for s in sources})

    @classmethod
    def paper_table2(cls) -> "Tolerances":
        """Table 2 of the paper read as tolerances: uniform +-0.02 (mm or rad) on every source
        of every chain (``dd`` exact)."""
        return cls.uniform(0.02)

    def replace(self, **sources: Any) -> "Tolerances":
        """A copy with some sources replaced (values as the constructor accepts)."""
        kw = {s: getattr(self, s) for s in ERROR_SOURCES}
        kw.update(sources)
        return Tolerances(**kw, source_file=self.source_file)

    def scaled(self, factor: float) -> "Tolerances":
        """Every width, mean, value and radius multiplied by ``factor`` (> 0)."""
        if not factor > 0:
            raise ParameterError(f"scale factor must be positive, got {factor}")
        kw = {}
        for s in ERROR_SOURCES:
            t = getattr(self, s)
            sc = lambda v: None if v is None else tuple(x * factor for x in v)  # noqa: E731
            kw[s] = SourceTolerance(s, t.dist, sc(t.mean), sc(t.half_width), sc(t.sigma), sc(t.radius), t.position)
        return Tolerances(**kw, source_file=self.source_file)

    # ------------------------------------------------------------------ views
    def items(self) -> list[SourceTolerance]:
        """The 9 source tolerances in :data:`ERROR_SOURCES` order."""
        return [getattr(self, s) for s in ERROR_SOURCES]

    def groups(self) -> list[InputGroup]:
        """All 25 inputs (source and chain), in parameter-vector order."""
        out = []
        for k, s in enumerate(PER_CHAIN_SOURCES):
            t = getattr(self, s)
            for i in range(3):
                out.append(InputGroup(f"{s}_{i + 1}", s, i + 1, 3 * k + i, t.dims))
        out.append(InputGroup("dd", "dd", 0, 24, self.dd.dims))
        return out

    def has_clearance(self, source: str | None = None) -> bool:
        srcs = CLEARANCE_SOURCES if source is None else (source,)
        return any(getattr(self, s).is_clearance for s in srcs)

    def group_std(self) -> NDArray[np.float64]:
        """Standard deviation of each of the 25 inputs (per component for clearances)."""
        out = np.zeros(25)
        for g in self.groups():
            t = getattr(self, g.source)
            out[g.index] = t.std()[max(g.chain - 1, 0)]
        return out

    def check_scale(self, robot: DeltaRobot) -> None:
        """Raise :class:`ParameterError` if a length tolerance could make an effective length
        non-positive: for ``r1, r2, a, c`` the largest deviations (6 sigma for a normal) plus the
        robot's own errors must stay below half the nominal length."""
        for name, srcs in _LENGTH_SOURCES.items():
            if name == "d":  # a tool offset may become slightly negative: harmless
                continue
            nominal = getattr(robot, name)
            dev = sum(float(getattr(self, s).bound().max()) for s in srcs)
            bias = sum(np.abs(np.asarray(getattr(robot.errors, s), dtype=float)) for s in srcs)
            if dev + float(np.max(bias)) >= 0.5 * nominal:
                keys = " + ".join(getattr(self, s).key for s in srcs)
                raise ParameterError(
                    f"{self.source_file}: tolerance {keys} (largest deviation {dev:g} mm) is too large "
                    f"for the nominal {name} = {nominal:g} mm (it must stay below half of it)")

    # ------------------------------------------------------------------ file
    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The tolerance file as a dict; sources without error are left out."""
        tol = {}
        for t in self.items():
            if t.dist == "fixed" and not any(t.mean):
                continue
            tol[t.key] = t.to_toml_value()
        return {"tolerances": tol}

    def to_toml_string(self) -> str:
        import tomli_w

        return ("# deltacomp tolerance file: keys and units as in the robot file's [errors];\n"
                "# a number h means uniform +-h, each chain independently\n" + tomli_w.dumps(self.to_dict()))

    @classmethod
    def from_dict(cls, data: Any, *, source: str = "<dict>") -> "Tolerances":
        """Build from the parsed TOML schema; errors name ``source`` and the key."""

        def fail(msg: str) -> RobotFileError:
            return RobotFileError(f"{source}: {msg}")

        if not isinstance(data, dict):
            raise fail("expected a table at top level")
        unknown = set(data) - {"tolerances"}
        if "tolerances" not in data:
            found = f" (found {sorted(unknown)} outside it)" if unknown else ""
            raise fail(f"missing table [tolerances]{found}")
        if unknown:
            raise fail(f"unknown table(s) {sorted(unknown)}; a tolerance file has one table [tolerances]")
        tab = data["tolerances"]
        if not isinstance(tab, dict):
            raise fail(f"[tolerances] must be a table, got {type(tab).__name__}")
        kw: dict[str, SourceTolerance] = {}
        for key, val in tab.items():
            if key not in _KEY_TO_SOURCE:
                hint = ""
                stem = key.rsplit("_", 1)[0]
                if stem in SOURCE_UNITS:
                    hint = f" (did you mean '{stem}_{SOURCE_UNITS[stem]}'? units are those of the robot file)"
                raise fail(f"[tolerances] unknown source key {key!r}{hint}; valid keys: {list(TOLERANCE_KEYS)}")
            s = _KEY_TO_SOURCE[key]
            try:
                kw[s] = _parse_source(s, key, val)
            except ParameterError as exc:
                raise fail(f"[tolerances] {exc}") from None
        return cls(**kw, source_file=source)

    @classmethod
    def from_toml_string(cls, text: str, *, source: str = "<string>") -> "Tolerances":
        from .io import parse_toml

        return cls.from_dict(parse_toml(text, source), source=source)

    @classmethod
    def from_toml(cls, path: str | Path) -> "Tolerances":
        """Read a tolerance file; a missing or invalid file raises :class:`RobotFileError`."""
        from .io import read_toml_text

        p = Path(path)
        text = read_toml_text(p, "tolerance")
        return cls.from_toml_string(text, source=str(p))

    def to_toml(self, path: str | Path) -> None:
        from .io import atomic_write_text

        atomic_write_text(path, self.to_toml_string())


def _parse_source(s: str, key: str, val: Any) -> SourceTolerance:
    if not isinstance(val, dict):
        if isinstance(val, (list, tuple)) or (isinstance(val, (int, float)) and not isinstance(val, bool)):
            return SourceTolerance(s, "uniform", half_width=_values(key, val, 1 if s == "dd" else 3,
                                                                    positive=True))
        raise ParameterError(f"{key}: expected a number, a list of 3 numbers or a table with 'dist', "
                             f"got {val!r}")
    if "dist" not in val:
        raise ParameterError(f"{key}: a table needs 'dist', one of {list(DISTRIBUTIONS)}")
    dist = val["dist"]
    if dist not in DISTRIBUTIONS:
        raise ParameterError(f"{key}: unknown distribution {dist!r}; valid: {list(DISTRIBUTIONS)}")
    need, opt = DISTRIBUTIONS[dist]
    bad = set(val) - {"dist", *need, *opt}
    if bad:
        raise ParameterError(f"{key}: dist {dist!r} takes {list(need + opt)}, not {sorted(bad)}")
    missing = [p for p in need if p not in val]
    if missing:
        raise ParameterError(f"{key}: dist {dist!r} needs {missing}")
    kw: dict[str, Any] = {p: val[p] for p in ("half_width", "sigma", "radius") if p in val}
    if dist == "fixed":
        kw["mean"] = val["value"]
    elif "mean" in val:
        kw["mean"] = val["mean"]
    if "position" in val:
        kw["position"] = val["position"]
    return SourceTolerance(s, dist, **kw)


def load_tolerances(spec: "str | Path | Tolerances") -> Tolerances:
    """Tolerances from a TOML path, the built-in name ``'paper-table2'``, or as is."""
    if isinstance(spec, Tolerances):
        return spec
    if str(spec) == "paper-table2":
        return Tolerances.paper_table2()
    return Tolerances.from_toml(spec)


# =========================================================================== sampling
@dataclass(frozen=True)
class RobotSample:
    """Sampled robots (leading axis ``n``): their error vectors and joint displacements.

    Attributes
    ----------
    errors : ndarray, (n, 25)
        Error parameters of each robot (the robot's own errors plus the draws), in
        :meth:`ErrorParams.vector_names` order, mm and rad. Clearance-model sources are 0 here.
    base_shift : ndarray, (n, 3, 2), mm
        Displacement of the revolute joint ``A_i`` (radial, vertical) for ``Re`` drawn as a
        clearance, else zeros.
    platform_shift : ndarray, (n, 3, 3), mm
        Displacement of driven arm i's spherical joint (radial, vertical, tangential) for ``rho``
        drawn as a clearance, else zeros.
    """

    errors: NDArray[np.float64]
    base_shift: NDArray[np.float64]
    platform_shift: NDArray[np.float64]

    def __len__(self) -> int:
        return self.errors.shape[0]


def _block_uniforms(seed: int, block: int, n: int) -> NDArray[np.float64]:
    """The uniforms ``(n, 25, 3)`` in (0, 1) of sample block ``block``."""
    ss = np.random.SeedSequence(seed, spawn_key=(block,))
    u = np.random.Generator(np.random.PCG64(ss)).random((n, 25, _DIMS_PER_GROUP))
    return np.maximum(u, 2.0**-60, out=u)


def _sample_from_uniforms(tol: Tolerances, robot: DeltaRobot, u: NDArray[np.float64]) -> RobotSample:
    n = u.shape[0]
    errors = np.broadcast_to(robot.errors.as_vector(), (n, 25)).copy()
    base = np.zeros((n, 3, 2))
    plat = np.zeros((n, 3, 3))
    for k, s in enumerate(ERROR_SOURCES):
        t: SourceTolerance = getattr(tol, s)
        sl = slice(3 * k, 3 * k + 3) if s != "dd" else slice(24, 25)
        d = t.dims
        x = t.transform(u[:, sl, : max(d, 1)])
        if t.is_clearance:
            if s == "Re":
                base = base + x
            else:
                plat = plat + x
        else:
            errors[:, sl] += x
    return RobotSample(errors=errors, base_shift=base, platform_shift=plat)


def sample_robots(robot: DeltaRobot, tol: Tolerances, n: int, seed: int = 0) -> RobotSample:
    """The first ``n`` robots :func:`run_monte_carlo` samples with this ``seed``.

    Parameters
    ----------
    robot : DeltaRobot
        Nominal geometry; its errors are added to every draw as a systematic offset.
    tol : Tolerances
    n : int
        Number of robots (>= 1).
    seed : int
    """
    n = _check_count("samples", n)
    parts = []
    for b in range(-(-n // BLOCK_SIZE)):
        m = min(BLOCK_SIZE, n - b * BLOCK_SIZE)
        parts.append(_sample_from_uniforms(tol, robot, _block_uniforms(seed, b, m)))
    return RobotSample(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(RobotSample)))


def sample_chains(robot: DeltaRobot, sample: RobotSample, theta: ArrayLike | None = None) -> ChainArrays:
    """Effective parameters of sampled robots as :class:`ChainArrays` with leading dims ``(n, 1)``.

    The fields broadcast against points or angles of shape ``(M, 3)``: evaluate all robots at
    all points with ``kinematics.solve_forward(theta, chains)``. A spherical-joint clearance with
    a tangential component needs the commanded angles ``theta (M, 3)`` rad: the fields are then
    ``(n, M, 3)`` (see the module docstring).
    """
    e = sample.errors
    n = e.shape[0]
    per = {s: e[:, 3 * k : 3 * k + 3] for k, s in enumerate(PER_CHAIN_SOURCES)}
    base, plat = sample.base_shift, sample.platform_shift
    r1 = robot.r1 + per["dr1"] + base[..., 0]
    r2 = robot.r2 + per["dr2"] + plat[..., 0]
    a = robot.a + per["da"] + per["Re"]
    c = robot.c + per["dc"] + per["rho"]
    alpha = np.asarray(robot.alpha) + per["dalpha"]
    dtheta = per["dtheta"]
    D = robot.d + e[:, 24:25]
    if np.any(base[..., 1]) or np.any(plat[..., 1]):
        D = D - base[..., 1] + plat[..., 1]
    f = [v[:, None, :] for v in (r1, r2, a, c, alpha, dtheta, D)]
    dt = plat[..., 2]
    if np.any(dt):
        if theta is None:
            raise ParameterError("a spherical-joint clearance with a tangential part needs the "
                                 "commanded angles theta to build the chains")
        th = as_batch3(theta, "theta")
        if th.ndim != 2:
            raise ParameterError(f"theta: expected shape (M, 3), got {th.shape}")
        r1f, r2f, af, alf, dthf = f[0], f[1], f[2], f[4], f[5]
        xl = r1f - r2f + af * np.cos(th[None, :, :] + dthf)
        t = dt[:, None, :]
        f[0] = r1f + (np.hypot(xl, t) - xl)
        f[4] = alf + np.arctan2(t, xl)
        for k in (1, 2, 3, 5, 6):
            f[k] = np.broadcast_to(f[k], (n, th.shape[0], f[k].shape[-1]))
    return ChainArrays(*f)


# =========================================================================== linear model
@dataclass(frozen=True)
class LinearPrediction:
    """The first-order (linear) model's prediction of the error distribution at each point.

    Attributes
    ----------
    mean : ndarray, (M, 3), mm
        Mean error (from the robot's own errors and the distributions' means).
    cov : ndarray, (M, 3, 3), mm^2
        Covariance of the error vector.
    contributions : ndarray, (M, 3, 25), mm^2
        Variance of each direction caused by each input (the diagonal of ``cov`` split by
        source and chain, in parameter-vector order).
    """

    mean: NDArray[np.float64]
    cov: NDArray[np.float64]
    contributions: NDArray[np.float64]

    @property
    def std(self) -> NDArray[np.float64]:
        """Standard deviation per direction ``(M, 3)`` mm."""
        return np.sqrt(np.einsum("...ii->...i", self.cov))

    @property
    def rms(self) -> NDArray[np.float64]:
        """Root mean square of the error length ``sqrt(E |dP|^2)``, ``(M,)`` mm."""
        return np.sqrt(np.einsum("...ii->...", self.cov) + np.sum(self.mean**2, axis=-1))

    def shares(self) -> NDArray[np.float64]:
        """Share of each input in the variance, pooled over points: ``(25, 4)`` for
        x, y, z and the whole error vector (columns sum to 1 unless there is no variance)."""
        c = np.nansum(self.contributions, axis=0)  # (3, 25)
        tot = c.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            per = (c / tot[:, None]).T
            allv = c.sum(axis=0) / tot.sum()
        return np.concatenate([per, allv[:, None]], axis=1)


def linear_prediction(robot: DeltaRobot, tol: Tolerances, points: ArrayLike) -> LinearPrediction:
    """Mean and covariance of the error at ``points (M, 3)`` mm under the linear model.

    Uses :func:`deltacomp.error_models.parameter_jacobian` at the nominal pose; joint
    displacements (``clearance``) enter through ``dT = J_P^-1 [2 u_i . dS_i]``. Points the
    nominal robot cannot reach raise :class:`~deltacomp.UnreachableError`; singular poses give
    NaN.
    """
    p = as_batch3(points, "points")
    nominal = robot.nominal()
    ch = nominal.chains()
    res = solve_inverse(p, ch)
    res.raise_if_unreachable(p)
    K = parameter_jacobian(p, res.theta, ch, check=False)  # (M, 3, 25)
    var = np.zeros(25)
    mean_e = robot.errors.as_vector().copy()
    for g in tol.groups():
        t: SourceTolerance = getattr(tol, g.source)
        ci = max(g.chain - 1, 0)
        if not t.is_clearance:
            var[g.index] = t.component_variance()[ci]
            mean_e[g.index] += t.mean[ci]
    contrib = K**2 * var  # (M, 3, 25)
    cov = np.einsum("mqk,mrk,k->mqr", K, K, var)
    if tol.has_clearance():
        u = loop_vectors(p, res.theta, ch)  # (M, 3 chains, 3 xyz)
        Jinv, _ = inv3(2.0 * u)
        al = np.asarray(nominal.alpha)
        er = np.stack([np.cos(al), np.zeros(3), -np.sin(al)], axis=-1)  # (3 chains, 3)
        ey = np.broadcast_to([0.0, 1.0, 0.0], (3, 3))
        ez = np.stack([np.sin(al), np.zeros(3), np.cos(al)], axis=-1)
        for s, basis in (("Re", (er, ey)), ("rho", (er, ey, ez))):
            t = getattr(tol, s)
            if not t.is_clearance:
                continue
            cvar = t.component_variance()
            k0 = PER_CHAIN_SOURCES.index(s) * 3
            for i in range(3):
                for e in basis:
                    # dT for a unit shift of S_i along e: J_P^-1[:, i] (2 u_i . e)
                    col = Jinv[:, :, i] * (2.0 * u[:, i, :] @ e[i])[:, None]  # (M, 3)
                    contrib[:, :, k0 + i] += col**2 * cvar[i]
                    cov += np.einsum("mq,mr->mqr", col, col) * cvar[i]
    mean = np.einsum("mqk,k->mq", K, mean_e)
    return LinearPrediction(mean=mean, cov=cov, contributions=contrib)


# =========================================================================== results
@dataclass(frozen=True, eq=False)
class Reliability:
    """Kinematic reliability: the probability that the error length stays within ``spec_mm``.

    Robot-points where the sampled robot cannot reach the pose, or reaches it near a parallel
    singularity (``MonteCarloResult.n_singular``), count as outside the spec.

    Attributes
    ----------
    spec_mm : float
    confidence : float
        Level of the Clopper-Pearson intervals.
    within, total : ndarray, (M,)
        Robots within spec and robots sampled at each point.
    p, lo, hi : ndarray, (M,)
        Estimate and interval per point.
    overall_p, overall_lo, overall_hi : float
        Over all robot-points.
    path_p, path_lo, path_hi : float
        Probability that a robot stays within spec at *every* point (the reliability of the
        whole trajectory or grid).
    """

    spec_mm: float
    confidence: float
    within: NDArray[np.int64]
    total: NDArray[np.int64]
    p: NDArray[np.float64]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    overall_p: float
    overall_lo: float
    overall_hi: float
    path_within: int
    path_p: float
    path_lo: float
    path_hi: float


@dataclass(frozen=True, eq=False)
class SourceShares:
    """Each input's share of the error variance (see the module docstring).

    Attributes
    ----------
    names : list of str
        The 25 inputs, ``'dr1_1' ... 'rho_3', 'dd'``.
    mc : ndarray, (25, 4)
        Monte Carlo first-order indices for x, y, z and the error vector (NaN for fixed inputs
        and when there are too few samples).
    linear : ndarray, (25, 4)
        The linear model's decomposition (exact for the linear model).
    input_std : ndarray, (25,)
        Standard deviation of each input (mm or rad; per component for clearances).
    samples : int
        Robots the Monte Carlo indices were estimated from.
    """

    names: list[str]
    sources: list[str]
    chains: list[int]
    mc: NDArray[np.float64]
    linear: NDArray[np.float64]
    input_std: NDArray[np.float64]
    samples: int

    def by_source(self, which: str = "mc") -> dict[str, float]:
        """``share_total`` summed over the chains of each source."""
        arr = self.mc if which == "mc" else self.linear
        out: dict[str, float] = {}
        for s, v in zip(self.sources, arr[:, 3]):
            out[s] = out.get(s, 0.0) + (0.0 if not np.isfinite(v) else float(v))
        return out

    def ranking(self, which: str = "mc") -> list[str]:
        """Input names by decreasing ``share_total``."""
        arr = (self.mc if which == "mc" else self.linear)[:, 3]
        key = np.where(np.isfinite(arr), arr, -np.inf)
        return [self.names[i] for i in np.argsort(-key, kind="stable")]


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """Result of :func:`run_monte_carlo` (all lengths mm).

    Per-point arrays have a leading axis ``M``; the quantity axis follows :data:`QUANTITIES`
    (``dx, dy, dz, length``). ``mean`` and ``std`` are of the signed errors (sample std,
    ``ddof=1``); ``percentiles`` and ``max`` of their absolute values.

    Attributes
    ----------
    points : ndarray, (M, 3)
    n_samples, seed : int
    n_ok, n_failed, n_singular : ndarray of int, (M,)
        Sampled robots that reached each pose / could not reach it / reached it near a parallel
        singularity (amplification above ``max_amplification``, or the forward refused the
        pose, reason 4); ``n_ok + n_failed + n_singular = n_samples``. Failed and near-singular
        robot-points are excluded from the error statistics and the shares and count as
        outside the spec.
    max_amplification : float
        The limit (mm/mm) of the near-singular test.
    mean, std, max : ndarray, (M, 4)
    rms : ndarray, (M,)
        ``sqrt(E |dP|^2)``.
    percentile_levels : tuple of float
        E.g. (50, 95, 99).
    percentiles : ndarray, (M, 4, P)
    overall_mean, overall_std, overall_max : ndarray, (4,)
        Over all robot-points.
    overall_rms : float
    overall_percentiles : ndarray, (4, P)
    histogram : LogHistogram
    overall_counts : ndarray of int, (4, n_bins)
        Histogram of |dx|, |dy|, |dz| and the length over all robot-points.
    percentile_relative_accuracy : float
        Bound of |reported - exact sample percentile| / exact.
    reliability : Reliability or None
    shares : SourceShares
    linear : LinearPrediction
    run : dict
        How the run was executed (scheduler, workers, chunk size, seconds); not part of the
        result proper, which does not depend on it.
    """

    points: NDArray[np.float64]
    n_samples: int
    seed: int
    n_ok: NDArray[np.int64]
    n_failed: NDArray[np.int64]
    n_singular: NDArray[np.int64]
    max_amplification: float
    mean: NDArray[np.float64]
    std: NDArray[np.float64]
    rms: NDArray[np.float64]
    max: NDArray[np.float64]
    percentile_levels: tuple[float, ...]
    percentiles: NDArray[np.float64]
    overall_mean: NDArray[np.float64]
    overall_std: NDArray[np.float64]
    overall_rms: float
    overall_max: NDArray[np.float64]
    overall_percentiles: NDArray[np.float64]
    histogram: LogHistogram
    overall_counts: NDArray[np.int64]
    percentile_relative_accuracy: float
    reliability: Reliability | None
    shares: SourceShares
    linear: LinearPrediction
    run: dict = field(default_factory=dict)

    def arrays(self) -> dict[str, Any]:
        """Every result value (not :attr:`run`) by name, for comparisons and export."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name in ("run", "histogram", "shares", "linear", "reliability"):
                continue
            out[f.name] = getattr(self, f.name)
        out["shares_mc"] = self.shares.mc
        out["shares_linear"] = self.shares.linear
        if self.reliability is not None:
            for f in fields(self.reliability):
                out[f"reliability_{f.name}"] = getattr(self.reliability, f.name)
        return out

    def identical(self, other: "MonteCarloResult") -> bool:
        """True if every result value is bitwise equal (NaN equal to NaN)."""
        a, b = self.arrays(), other.arrays()
        if a.keys() != b.keys():
            return False
        for k in a:
            x, y = np.asarray(a[k]), np.asarray(b[k])
            if x.shape != y.shape:
                return False
            if x.dtype.kind == "f":
                if not np.array_equal(x, y, equal_nan=True):
                    return False
            elif not np.array_equal(x, y):
                return False
        return True


# =========================================================================== the run
#: Largest number of points the Monte Carlo shares are estimated on (evenly spaced).
SOBOL_MAX_POINTS = 128
#: Default robot-points per chunk.
DEFAULT_CHUNK_POINTS = 1 << 19


@dataclass(frozen=True)
class _Job:
    """Everything a chunk needs (picklable, small)."""

    robot: DeltaRobot
    tol: Tolerances
    points: NDArray[np.float64]
    theta: NDArray[np.float64]
    seed: int
    n_samples: int
    spec_mm: float | None
    hist: LogHistogram
    sobol_blocks: int
    sobol_groups: tuple[InputGroup, ...]
    sobol_points: NDArray[np.int64]  # indices of the points the shares are estimated on
    max_amplification: float
    amp_radius: NDArray[np.float64]  # (M,) mm, see _amplification_radius
    nominal_chains: ChainArrays  # the nominal robot's, fields (3,) (D (1,))


@dataclass(frozen=True)
class _Chunk:
    """Blocks ``first_block .. first_block + n_blocks - 1`` at points ``p0 .. p1 - 1``."""

    first_block: int
    n_blocks: int
    p0: int
    p1: int


@dataclass
class _ChunkResult:
    chunk: _Chunk
    robots: int
    moments: list  # per block: (n, mean, m2), each (Q, 4)
    sobol: list  # per Sobol block: [(counts (Bg, S), sums (Bg, S, 3)) per group], S Sobol points here
    counts: NDArray[np.int64]  # (Q, 4, n_bins)
    maxabs: NDArray[np.float64]  # (Q, 4)
    n_failed: NDArray[np.int64]  # (Q,)
    n_singular: NDArray[np.int64]  # (Q,)
    within: NDArray[np.int64] | None  # (Q,)
    inside_all: NDArray[np.bool_] | None  # (K,) robots within spec at every point of the chunk


def _group_bins(u: NDArray[np.float64], dims: int) -> tuple[NDArray[np.int64], int]:
    b = _SOBOL_BINS_PER_DIM[dims]
    idx = np.zeros(u.shape[0], dtype=np.int64)
    for d in range(dims):
        idx = idx * b + np.minimum((u[:, d] * b).astype(np.int64), b - 1)
    return idx, b**dims


def _amplification_radius(points, theta, chains: ChainArrays, max_amplification: float):
    """Per point, the radius ``R`` (mm) of the cheap test of the near-singular check.

    With ``U0`` the nominal robot's unit arm directions at ``points (M, 3)`` (commanded angles
    ``theta``) and ``U`` a sampled robot's at its reached point ``T``: every arm vector
    ``u_i = T - S_i`` differs from the nominal ``u0_i = P - S0_i`` by at most
    ``e = |T - P| + |S_i - S0_i| <= |dP| + b`` (:func:`_centre_shift_bound`), so (Dunkl-Williams
    inequality, ``|u_i| >= |u0_i| - e``) each unit row by at most ``2 e / (2 n0 - e)``, ``n0 =
    min_i |u0_i|``, and ``||U - U0||_2 <= ||U - U0||_F <= sqrt(3)`` times that. By Weyl's
    inequality ``sigma_min(U) >= sigma_min(U0) - ||U - U0||_2``, and the amplification is
    ``1 / sigma_min(U)``. So where ``|dP| + b <= R = 2 g n0 / (2 sqrt(3) + g)``, ``g =
    sigma_min(U0) - 1 / max_amplification``, the robot-point is certainly not near singular;
    only the others are evaluated (:func:`_amplification_exceeds`). ``R`` is shrunk by a
    relative 1e-8 and 1e-9 mm so that rounding cannot let a near-singular pose pass. ``-inf``
    where the nominal pose is itself near singular (``g <= 0``), ``+inf`` for
    ``max_amplification = inf`` (nothing to check).
    """
    if math.isinf(max_amplification):
        return np.full(len(points), np.inf)
    sig0 = 1.0 / amplification(points, theta, chains).length  # sigma_min(U0)
    u0 = loop_vectors(points, theta, chains)
    n0 = np.sqrt(np.einsum("...ik,...ik->...i", u0, u0)).min(axis=-1)
    with np.errstate(invalid="ignore"):
        g = sig0 - (1.0 + 1e-8) / max_amplification
        R = 2.0 * g * n0 / (2.0 * math.sqrt(3.0) + g)
        R = R * (1.0 - 1e-8) - 1e-9
    return np.where(np.isfinite(R) & (g > 0), R, -np.inf)


def _centre_shift_bound(chains: ChainArrays, nominal: ChainArrays) -> NDArray[np.float64]:
    """``b``, an upper bound (mm) on ``max_i |S_i - S0_i|`` over all commanded angles: how far
    the sampled robots' sphere centres (:func:`~deltacomp.kinematics.elbow_centres`) are from
    the nominal robot's, shape ``(K, 1)`` or ``(K, Q)`` as the fields of ``chains``.

    ``S = R(alpha) (x_l, y_l)`` with ``x_l = r1 - r2 + a cos(th + dth)``, ``y_l = -a sin(th +
    dth) - D`` and ``R(alpha)`` the rotation about Y, so ``|S - S0| <= |d(r1 - r2)| + |dD| +
    |da| + a0 |d dth| + (|r1_0 - r2_0| + a0) |d alpha|`` (exact, not first-order:
    ``|e^(i phi) - e^(i th)| <= |phi - th|``).
    """
    r12_0 = nominal.r1 - nominal.r2
    b = np.abs(chains.r1 - chains.r2 - r12_0)
    b = b + np.abs(chains.D - nominal.D)
    b += np.abs(chains.a - nominal.a)
    b += nominal.a * np.abs(chains.dtheta - nominal.dtheta)
    b += (np.abs(r12_0) + nominal.a) * np.abs(chains.alpha - nominal.alpha)
    return b.max(axis=-1)


def _amplification_exceeds(points, theta, chains: ChainArrays,
                           max_amplification: float) -> NDArray[np.bool_]:
    """``amplification(points, theta, chains).length > max_amplification`` without the SVDs.

    The amplification is ``1 / sigma_min(U)``, ``U`` the unit arm directions, and
    ``sigma_min(U)^2`` the smallest eigenvalue of their Gram matrix ``G = U U^T`` (unit
    diagonal, off-diagonal ``g01, g02, g12``). So the amplification exceeds ``X`` exactly when
    ``H = G - I / X^2`` is not positive definite, i.e. (Sylvester) when one of its leading
    minors ``m2 = s^2 - g01^2`` or ``m3 = s^3 - s (g01^2 + g02^2 + g12^2) + 2 g01 g02 g12``
    (``s = 1 - 1 / X^2``) is negative. The minors are O(1) with rounding errors below 1e-14;
    where one that decides is within 1e-12 of 0 (the amplification within about 1e-12 relative
    of ``X``, where the rounding of the SVD matters), the decision is left to
    :func:`~deltacomp.kinematics.amplification` itself, so the result is the same as its.
    """
    u = loop_vectors(points, theta, chains)
    with np.errstate(invalid="ignore", divide="ignore"):
        un = u / np.linalg.norm(u, axis=-1, keepdims=True)  # as amplification() forms it
    g01 = np.einsum("...k,...k->...", un[..., 0, :], un[..., 1, :])
    g02 = np.einsum("...k,...k->...", un[..., 0, :], un[..., 2, :])
    g12 = np.einsum("...k,...k->...", un[..., 1, :], un[..., 2, :])
    sd = 1.0 - 1.0 / (max_amplification * max_amplification)
    m2 = sd * sd - g01 * g01
    m3 = sd * (sd * sd - (g01 * g01 + g02 * g02 + g12 * g12)) + 2.0 * g01 * g02 * g12
    e = 1e-12
    out = (m2 < -e) | ((m2 > e) & (m3 < -e))
    unsure = ~((m2 < -e) | ((m2 > e) & (np.abs(m3) > e)))  # also NaN
    if unsure.any():
        sub = ChainArrays(*(np.broadcast_to(f, u.shape[:-2] + (np.shape(f)[-1],))[unsure]
                            for f in chains))
        out[unsure] = amplification(points[unsure], theta[unsure], sub).length > max_amplification
    return out


def _near_singular(job: _Job, c: _Chunk, fw, chains: ChainArrays, theta, L) -> NDArray[np.bool_]:
    """``(K, Q)``: robot-points near a parallel singularity (see the module docstring): the
    forward refused the pose (reason 4), or ``amplification(reached, theta, chains).length >
    max_amplification``, evaluated (:func:`_amplification_exceeds`) only where
    :func:`_amplification_radius`'s test cannot exclude it."""
    sing = fw.reason == 4
    R = job.amp_radius[c.p0 : c.p1]
    if np.all(R == np.inf):
        return sing
    b = _centre_shift_bound(chains, job.nominal_chains)  # (K, 1) or (K, Q)
    with np.errstate(invalid="ignore"):
        cand = fw.reachable & ~(L + b <= R)
    ki, qi = np.nonzero(cand)
    if ki.size:
        K, Q = cand.shape
        sub = ChainArrays(*(np.broadcast_to(f, (K, Q, np.shape(f)[-1]))[ki, qi] for f in chains))
        sing[ki, qi] = _amplification_exceeds(fw.points[ki, qi], theta[qi], sub, job.max_amplification)
    return sing


def _run_chunk(job: _Job, c: _Chunk) -> _ChunkResult:
    """Sample the chunk's blocks and compute their statistics at the chunk's points."""
    B = BLOCK_SIZE
    sizes = [min(B, job.n_samples - b * B) for b in range(c.first_block, c.first_block + c.n_blocks)]
    us = [_block_uniforms(job.seed, c.first_block + j, m) for j, m in enumerate(sizes)]
    u = np.concatenate(us) if len(us) > 1 else us[0]
    sample = _sample_from_uniforms(job.tol, job.robot, u)
    theta = job.theta[c.p0 : c.p1]
    chains = sample_chains(job.robot, sample, theta)
    fw = solve_forward(theta, chains)
    K, Q = fw.reachable.shape
    X = np.empty((K, Q, 4))  # dx, dy, dz, length
    d = X[..., :3]
    np.subtract(fw.points, job.points[c.p0 : c.p1], out=d)
    L = X[..., 3]
    np.multiply(d[..., 0], d[..., 0], out=L)
    L += d[..., 1] * d[..., 1]
    L += d[..., 2] * d[..., 2]
    np.sqrt(L, out=L)
    sing = _near_singular(job, c, fw, chains, theta, L)
    ok = fw.reachable & ~sing
    n_failed = (~fw.reachable & ~sing).sum(axis=0).astype(np.int64)
    n_singular = sing.sum(axis=0).astype(np.int64)
    del fw, chains, sing
    allok = bool(ok.all())
    okq = None if allok else ok[..., None]
    counts = job.hist.counts(X, okq, absolute=True)
    if allok:
        maxabs = np.maximum(X.max(axis=0), -X.min(axis=0))
    else:
        maxabs = np.maximum(np.where(okq, X, -np.inf).max(axis=0), -np.where(okq, X, np.inf).min(axis=0))
    within = inside_all = None
    if job.spec_mm is not None:
        inside = ok & (L <= job.spec_mm)
        within = inside.sum(axis=0).astype(np.int64)
        inside_all = inside.all(axis=1)
    sp = job.sobol_points
    sp = sp[(sp >= c.p0) & (sp < c.p1)] - c.p0
    moments, sobol = [], []
    start = 0
    for j, m in enumerate(sizes):
        sl = slice(start, start + m)
        start += m
        moments.append(block_moments(X[sl], okq[sl] if okq is not None else None, axis=0))
        if c.first_block + j < job.sobol_blocks:
            sobol.append(_sobol_block(job, u[sl], d[sl][:, sp], ok[sl][:, sp]))
    return _ChunkResult(c, K, moments, sobol, counts, maxabs, n_failed, n_singular, within, inside_all)


def _sobol_block(job: _Job, u, d, ok):
    """Per input group: robots (weights) and sums of the errors per bin of its uniforms."""
    n, S = ok.shape
    y = np.where(ok[..., None], d, 0.0).reshape(n, S * 3)
    w = ok.astype(np.float64)
    out = []
    for g in job.sobol_groups:
        bins, nb = _group_bins(u[:, g.index, :], g.dims)
        ic = bins[:, None] * S + np.arange(S)[None, :]
        cnt = np.bincount(ic.ravel(), weights=w.ravel(), minlength=nb * S).reshape(nb, S)
        isum = bins[:, None] * (S * 3) + np.arange(S * 3)[None, :]
        sums = np.bincount(isum.ravel(), weights=y.ravel(), minlength=nb * S * 3).reshape(nb, S, 3)
        out.append((cnt, sums))
    return out


class _Accumulator:
    """Merges chunk results strictly in plan order (block ranges, and points within them)."""

    def __init__(self, job: _Job, plan: list[_Chunk]):
        M = job.points.shape[0]
        S = job.sobol_points.size
        self.job = job
        self.plan = plan
        self.next = 0
        self.mom = (np.zeros((M, 4), np.int64), np.zeros((M, 4)), np.zeros((M, 4)))
        self.sobol_mom = tuple(np.zeros_like(a) for a in self.mom)  # after the last Sobol block
        self.sobol = [(np.zeros((_SOBOL_BINS_PER_DIM[g.dims] ** g.dims, S)),
                       np.zeros((_SOBOL_BINS_PER_DIM[g.dims] ** g.dims, S, 3))) for g in job.sobol_groups]
        self.counts = np.zeros((M, 4, job.hist.n_bins), np.int64)
        self.maxabs = np.full((M, 4), -np.inf)
        self.n_failed = np.zeros(M, np.int64)
        self.n_singular = np.zeros(M, np.int64)
        self.within = np.zeros(M, np.int64)
        self.path_within = 0
        self._inside: NDArray[np.bool_] | None = None

    def add(self, r: _ChunkResult) -> None:
        c = r.chunk
        if self.next >= len(self.plan) or c != self.plan[self.next]:
            raise RuntimeError(f"chunk {c} merged out of order")
        self.next += 1
        pts = slice(c.p0, c.p1)
        sp = self.job.sobol_points
        cols = np.flatnonzero((sp >= c.p0) & (sp < c.p1))
        for j, m in enumerate(r.moments):
            cur = tuple(a[pts] for a in self.mom)
            new = merge_moments(cur, m)
            for a, v in zip(self.mom, new):
                a[pts] = v
            b = c.first_block + j
            if b < self.job.sobol_blocks:
                for (C, Ssum), (c1, s1) in zip(self.sobol, r.sobol[j]):
                    C[:, cols] += c1
                    Ssum[:, cols] += s1
            if b == self.job.sobol_blocks - 1:
                for a, snap in zip(self.mom, self.sobol_mom):
                    snap[pts] = a[pts]
        self.counts[pts] += r.counts
        np.maximum(self.maxabs[pts], r.maxabs, out=self.maxabs[pts])
        self.n_failed[pts] += r.n_failed
        self.n_singular[pts] += r.n_singular
        if r.within is not None:
            self.within[pts] += r.within
            self._inside = r.inside_all if self._inside is None else self._inside & r.inside_all
        last_of_blocks = self.next == len(self.plan) or self.plan[self.next].first_block != c.first_block
        if last_of_blocks:
            if self._inside is not None:
                self.path_within += int(self._inside.sum())
            self._inside = None


def _plan(n_samples: int, n_points: int, chunk_points: int) -> list[_Chunk]:
    """Chunks of whole blocks and a range of points, at most ``chunk_points`` robot-points each
    (but at least one block at one point)."""
    n_blocks = -(-n_samples // BLOCK_SIZE)
    robots = min(n_samples, max(BLOCK_SIZE, (chunk_points // max(n_points, 1)) // BLOCK_SIZE * BLOCK_SIZE))
    per_blocks = max(1, -(-robots // BLOCK_SIZE))
    per_points = min(n_points, max(1, chunk_points // (per_blocks * BLOCK_SIZE)))
    return [_Chunk(b, min(per_blocks, n_blocks - b), p, min(p + per_points, n_points))
            for b in range(0, n_blocks, per_blocks) for p in range(0, n_points, per_points)]


def _check_count(name: str, n: Any) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        if isinstance(n, float) and n.is_integer() and n >= 1:
            return int(n)
        raise DeltaCompError(f"{name}: expected a whole number >= 1, got {n!r}")
    return int(n)


def _histogram_for(M: int, budget_cells: int) -> LogHistogram:
    """The finest histogram (at most 1024 bins per octave) with M * 4 * n_bins <= budget."""
    for m in range(10, -1, -1):
        h = LogHistogram(mantissa_bits=m)
        if M * 4 * h.n_bins <= budget_cells or m == 0:
            return h
    raise AssertionError


def _iter_local(job: _Job, chunks, workers: int) -> Iterator[_ChunkResult]:
    if workers <= 1 or len(chunks) <= 1:
        for c in chunks:
            yield _run_chunk(job, c)
        return
    from concurrent.futures import ThreadPoolExecutor

    window = 2 * workers
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="deltacomp-mc") as ex:
        pending: deque = deque()
        it = iter(chunks)
        for c in it:
            pending.append(ex.submit(_run_chunk, job, c))
            if len(pending) >= window:
                break
        try:
            while pending:
                res = pending.popleft().result()
                nxt = next(it, None)
                if nxt is not None:
                    pending.append(ex.submit(_run_chunk, job, nxt))
                yield res
        finally:
            for f in pending:
                f.cancel()


def _dask_imports():
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise DeltaCompError(
            "the dask scheduler needs the optional dependency dask.distributed: "
            "pip install \"deltacomp[dask]\"") from None
    return Client, LocalCluster


def _iter_dask(job: _Job, chunks, workers: int, address: str | None, timeout_s: float,
               client=None, info: dict | None = None) -> Iterator[_ChunkResult]:
    """Chunk results computed on a Dask cluster; ``info['workers']`` gets the number of
    workers the cluster has (for an existing cluster that is its own, not ``workers``)."""
    Client, LocalCluster = _dask_imports()
    own_client = client is None
    cluster = None
    if own_client:
        if address:
            try:
                client = Client(address, timeout=timeout_s)
            except (OSError, TimeoutError) as exc:
                raise DeltaCompError(
                    f"cannot connect to the Dask scheduler at {address} within {timeout_s:g} s "
                    f"({type(exc).__name__}: {exc}); is the scheduler running and reachable?") from None
            except Exception as exc:  # e.g. something that is not a Dask scheduler answered
                raise DeltaCompError(
                    f"cannot talk to a Dask scheduler at {address} ({type(exc).__name__}: "
                    f"{str(exc)[:200]}); is it a dask.distributed scheduler address "
                    f"(tcp://HOST:PORT)?") from None
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
    try:
        jf = client.scatter(job, broadcast=True)
        n_workers = len(client.scheduler_info().get("workers", {}))
        if info is not None:
            info["workers"] = n_workers
        window = max(2, 2 * n_workers or 2)
        pending: deque = deque()
        it = iter(chunks)
        for c in it:
            pending.append(client.submit(_run_chunk, jf, c, pure=False))
            if len(pending) >= window:
                break
        while pending:
            res = pending.popleft().result()
            nxt = next(it, None)
            if nxt is not None:
                pending.append(client.submit(_run_chunk, jf, nxt, pure=False))
            yield res
    finally:
        if own_client:
            client.close()
            if cluster is not None:
                cluster.close()


def _sobol_kappa(t: SourceTolerance, chain: int, dims: int) -> float:
    """Fraction of a source's variance its equal-probability bins retain (linear response)."""
    b = _SOBOL_BINS_PER_DIM[dims]
    sub = {1: 64, 2: 16, 3: 8}[dims]
    g = (np.arange(b * sub) + 0.5) / (b * sub)
    grids = np.meshgrid(*([g] * dims), indexing="ij")
    uu = np.stack([x.ravel() for x in grids], axis=-1)  # (G, dims)
    ufull = np.full((uu.shape[0], t.n_chains, max(t.dims, 1)), 0.5)
    ufull[:, chain, :dims] = uu
    x = t.transform(ufull)[:, chain]
    x = x.reshape(x.shape[0], -1)  # (G, k)
    bins, nb = _group_bins(uu, dims)
    cnt = np.bincount(bins, minlength=nb)
    means = np.stack([np.bincount(bins, x[:, j], minlength=nb) / cnt for j in range(x.shape[1])], -1)
    between = np.sum(cnt[:, None] * (means - x.mean(0)) ** 2) / x.shape[0]
    total = np.sum(np.var(x, axis=0))
    return float(between / total)


def _finish_sobol(acc: _Accumulator, job: _Job) -> tuple[NDArray[np.float64], int]:
    """First-order indices ``(25, 4)`` (x, y, z, error vector) pooled over the Sobol points."""
    mc = np.full((25, 4), np.nan)
    sp = job.sobol_points
    n_all, mean_all, m2_all = (a[sp] for a in acc.sobol_mom)
    n = n_all[:, :3].astype(float)  # (S, 3)
    mean = mean_all[:, :3]
    sst = m2_all[:, :3]
    samples = int(min(job.n_samples, job.sobol_blocks * BLOCK_SIZE))
    var_tot = np.where(n > 0, sst / np.maximum(n, 1), 0.0)
    for g, (cnt, sums) in zip(job.sobol_groups, acc.sobol):
        t = getattr(job.tol, g.source)
        kappa = _sobol_kappa(t, max(g.chain - 1, 0), g.dims)
        with np.errstate(invalid="ignore", divide="ignore"):
            ybar = sums / cnt[..., None]  # (nb, S, 3)
            dev = np.where(cnt[..., None] > 0, ybar - mean[None], 0.0)
            ssb = np.sum(cnt[..., None] * dev * dev, axis=0)  # (S, 3)
            beff = (cnt > 0).sum(axis=0)[:, None].astype(float)
            msw = (sst - ssb) / (n - beff)
            V = (ssb - (beff - 1) * msw) / n / kappa
        valid = np.broadcast_to(n - beff > 0, V.shape)  # enough robots per bin at this point
        if not valid.any():
            continue
        Vv = np.where(valid, V, 0.0)
        tot = np.where(valid, var_tot, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mc[g.index, :3] = Vv.sum(axis=0) / tot.sum(axis=0)
            mc[g.index, 3] = Vv.sum() / tot.sum()
    for g in job.tol.groups():
        if g.dims == 0:
            mc[g.index] = 0.0
    return mc, samples


def run_monte_carlo(
    robot: DeltaRobot,
    tolerances: Tolerances,
    points: ArrayLike,
    n_samples: int,
    *,
    seed: int = 0,
    spec_mm: float | None = None,
    confidence: float = 0.95,
    percentiles: Sequence[float] = (50.0, 95.0, 99.0),
    chunk_size: int | None = None,
    workers: int | None = None,
    scheduler: str = "local",
    address: str | None = None,
    dask_timeout_s: float = 5.0,
    dask_client: Any = None,
    sobol_samples: int = 1 << 16,
    histogram_cells: int = 1 << 25,
    progress: bool | Progress = False,
    max_amplification: float = DEFAULT_MAX_AMPLIFICATION,
) -> MonteCarloResult:
    """Monte Carlo tolerance analysis with the exact error model.

    Parameters
    ----------
    robot : DeltaRobot
        Nominal geometry (its own errors, if any, offset every sampled robot).
    tolerances : Tolerances
    points : array_like, (M, 3), mm
        Desired tool positions; all must be reachable by the nominal robot.
    n_samples : int
        Number of sampled robots N (>= 1).
    seed : int
        The result depends only on ``seed`` and the inputs, never on ``chunk_size``,
        ``workers`` or ``scheduler``.
    spec_mm : float, optional
        Error-length limit for the kinematic reliability (> 0).
    confidence : float
        Level of the reliability's Clopper-Pearson intervals.
    percentiles : sequence of float
        Percentiles (0, 100] of |dx|, |dy|, |dz| and the error length.
    chunk_size : int, optional
        Robot-points per chunk (default :data:`DEFAULT_CHUNK_POINTS` = 2**19). A chunk is whole
        blocks of :data:`BLOCK_SIZE` robots at a range of points, at least one block at one
        point; the working memory is about 380 bytes per robot-point per worker (measured
        with tracemalloc), plus the histograms.
    workers : int, optional
        Threads (local) or Dask workers of a LocalCluster; default the number of CPUs.
    scheduler : {'local', 'dask'}
    address : str, optional
        ``tcp://HOST:PORT`` of a running Dask scheduler (``scheduler='dask'``); without it a
        LocalCluster is started.
    dask_timeout_s : float
        Connection timeout for ``address``.
    dask_client : dask.distributed.Client, optional
        Use this client instead of connecting.
    sobol_samples : int
        Robots used for the Monte Carlo shares (the first ones), evaluated at up to
        :data:`SOBOL_MAX_POINTS` evenly spaced points.
    histogram_cells : int
        Budget of histogram bins, ``M x 4 x n_bins`` (8 bytes each, default 2**25 = 256 MiB);
        sets the percentile accuracy (0.1 % up to 273 points, 0.4 % for 961, 6 % for 10 000).
    progress : bool or Progress
        Show a progress bar with ETA on stderr (only on a terminal, after a second).
    max_amplification : float
        Limit (mm/mm, >= 1; ``inf`` tests only the forward's reason 4) of the error
        amplification of a sampled robot's reached pose above which the robot-point is near a
        parallel singularity: counted in ``n_singular`` and left out of the statistics (default
        :data:`~deltacomp.kinematics.DEFAULT_MAX_AMPLIFICATION`).
    """
    t0 = time.perf_counter()
    if not isinstance(robot, DeltaRobot):
        raise DeltaCompError(f"robot: expected a DeltaRobot, got {type(robot).__name__}")
    if not isinstance(tolerances, Tolerances):
        raise DeltaCompError(f"tolerances: expected Tolerances, got {type(tolerances).__name__}")
    n_samples = _check_count("samples", n_samples)
    seed = int(seed)
    if seed < 0:
        raise DeltaCompError(f"seed: expected an integer >= 0, got {seed}")
    if spec_mm is not None and not (math.isfinite(spec_mm) and spec_mm > 0):
        raise DeltaCompError(f"spec: expected a positive length in mm, got {spec_mm}")
    if not 0 < confidence < 1:
        raise DeltaCompError(f"confidence: expected a value in (0, 1), got {confidence}")
    levels = tuple(float(p) for p in percentiles)
    if not levels or any(not (0 < p <= 100) for p in levels):
        raise DeltaCompError(f"percentiles: expected values in (0, 100], got {list(percentiles)}")
    if scheduler not in ("local", "dask"):
        raise DeltaCompError(f"scheduler: expected 'local' or 'dask', got {scheduler!r}")
    if (isinstance(max_amplification, bool)
            or not isinstance(max_amplification, (int, float, np.integer, np.floating))
            or not max_amplification >= 1.0):
        raise DeltaCompError("max_amplification: expected a number >= 1 (mm of tool per mm of "
                             f"driven-arm error), got {max_amplification!r}")
    max_amplification = float(max_amplification)
    workers = (os.cpu_count() or 1) if workers is None else _check_count("workers", workers)
    p = as_batch3(points, "points")
    if p.ndim != 2:
        raise DeltaCompError(f"points: expected shape (M, 3), got {p.shape}")
    M = p.shape[0]
    if M < 1:
        raise DeltaCompError("points: no points given")
    chunk_points = DEFAULT_CHUNK_POINTS if chunk_size is None else _check_count("chunk size", chunk_size)
    tolerances.check_scale(robot)
    nominal = robot.nominal()
    nom_chains = nominal.chains()
    inv = solve_inverse(p, nom_chains)
    inv.raise_if_unreachable(p)
    groups = tuple(g for g in tolerances.groups() if g.dims > 0)
    sobol_blocks = -(-min(n_samples, _check_count("sobol samples", sobol_samples)) // BLOCK_SIZE)
    sobol_points = np.unique(np.linspace(0, M - 1, min(M, SOBOL_MAX_POINTS)).round().astype(np.int64))
    job = _Job(robot=robot, tol=tolerances, points=p, theta=inv.theta, seed=seed,
               n_samples=n_samples, spec_mm=spec_mm, hist=_histogram_for(M, histogram_cells),
               sobol_blocks=sobol_blocks, sobol_groups=groups, sobol_points=sobol_points,
               max_amplification=max_amplification, nominal_chains=nom_chains,
               amp_radius=_amplification_radius(p, inv.theta, nom_chains, max_amplification))
    chunks = _plan(n_samples, M, chunk_points)
    if isinstance(progress, Progress):
        bar = progress
    else:
        bar = Progress(n_samples * M, "deltacomp tolerance (robot-points)", enabled=bool(progress))
    acc = _Accumulator(job, chunks)
    info = {"workers": workers}
    if scheduler == "dask":
        results = _iter_dask(job, chunks, workers, address, dask_timeout_s, dask_client, info)
    else:
        results = _iter_local(job, chunks, workers)
    try:
        for r in results:
            acc.add(r)
            bar.update(r.robots * (r.chunk.p1 - r.chunk.p0))
    finally:
        bar.close()
    return _finish(acc, job, levels, confidence, tolerances, robot, {
        "scheduler": scheduler, "workers": info["workers"], "chunk_size": chunk_points,
        "chunk_robots": chunks[0].n_blocks * BLOCK_SIZE, "chunk_points": chunks[0].p1 - chunks[0].p0,
        "chunks": len(chunks), "block_size": BLOCK_SIZE, "address": address,
        "elapsed_s": time.perf_counter() - t0})


def _finish(acc: _Accumulator, job: _Job, levels, confidence, tol, robot, run) -> MonteCarloResult:
    n, mean, m2 = acc.mom
    with np.errstate(invalid="ignore", divide="ignore"):
        std = np.where(n > 1, np.sqrt(m2 / np.maximum(n - 1, 1)), np.nan)
        mean = np.where(n > 0, mean, np.nan)
        rms = np.sqrt(np.sum(m2[:, :3] / np.maximum(n[:, :3], 1) + mean[:, :3] ** 2, axis=1))
    maxabs = np.where(np.isfinite(acc.maxabs), acc.maxabs, np.nan)
    q = np.array(levels) / 100.0
    pct = job.hist.quantiles(acc.counts, q, maxabs)
    on, om, om2 = combine_moments(n, np.nan_to_num(mean), m2, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ostd = np.where(on > 1, np.sqrt(om2 / np.maximum(on - 1, 1)), np.nan)
        omean = np.where(on > 0, om, np.nan)
        orms = float(np.sqrt(np.sum(om2[:3] / max(on[0], 1) + om[:3] ** 2)))
    ocounts = acc.counts.sum(axis=0)
    omax = np.nanmax(maxabs, axis=0) if np.isfinite(maxabs).any() else np.full(4, np.nan)
    opct = job.hist.quantiles(ocounts, q, omax)
    n_ok = n[:, 0].copy()
    rel = None
    if job.spec_mm is not None:
        total = np.full(n_ok.shape, job.n_samples, dtype=np.int64)
        lo, hi = clopper_pearson(acc.within, total, confidence)
        W, T = int(acc.within.sum()), int(total.sum())
        olo, ohi = clopper_pearson(W, T, confidence)
        plo, phi = clopper_pearson(acc.path_within, job.n_samples, confidence)
        rel = Reliability(
            spec_mm=float(job.spec_mm), confidence=confidence, within=acc.within.copy(), total=total,
            p=acc.within / total, lo=lo, hi=hi, overall_p=W / T, overall_lo=float(olo),
            overall_hi=float(ohi), path_within=acc.path_within,
            path_p=acc.path_within / job.n_samples, path_lo=float(plo), path_hi=float(phi))
    lin = linear_prediction(robot, tol, job.points)
    mc_shares, ns = _finish_sobol(acc, job)
    groups = tol.groups()
    shares = SourceShares(names=[g.name for g in groups], sources=[g.source for g in groups],
                          chains=[g.chain for g in groups], mc=mc_shares, linear=lin.shares(),
                          input_std=tol.group_std(), samples=ns)
    return MonteCarloResult(
        points=job.points, n_samples=job.n_samples, seed=job.seed, n_ok=n_ok, n_failed=acc.n_failed,
        n_singular=acc.n_singular, max_amplification=job.max_amplification,
        mean=mean, std=std, rms=rms, max=maxabs, percentile_levels=levels, percentiles=pct,
        overall_mean=omean, overall_std=ostd, overall_rms=orms, overall_max=omax,
        overall_percentiles=opct, histogram=job.hist, overall_counts=ocounts,
        percentile_relative_accuracy=job.hist.relative_accuracy, reliability=rel, shares=shares,
        linear=lin, run=run)
