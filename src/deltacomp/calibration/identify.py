"""Identifiability: what a set of measurements can identify, from the SVD of the column-scaled
identification Jacobian: numerical rank, condition number, every unidentifiable direction written
with parameter names, and a base (identifiable) parameter set chosen automatically.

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
from dataclasses import dataclass, replace
from typing import Any, Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from ..geometry import DeltaRobot
from ._json import _json_safe
from .measurements import Measurements, _and
from .model import FRAME_NAMES, _make_model, _start_vector, parameter_candidates, resolve_names

__all__ = ["EXACT_RTOL", "BlindDirection", "Dependency", "Identifiability", "identifiability"]

#: The relative singular value (and relative visibility) below which a direction is not seen at
#: all: rounding noise of the Jacobian (about 1e-16 relative) times the size of the problem is far
#: below it, and the faintest direction a fit can see (the probe's rods against the radius, about
#: 1e-4) far above. The exact-rank tolerance of :func:`identifiability` and :func:`calibrate`'s
#: default for rows that measure positions.
EXACT_RTOL: float = 1e-8

# Which parameter to fix first when a set of parameters cannot be separated: the clearance terms
# (they act exactly like the dimension errors), the moving-platform radius (only r1 - r2 counts),
# then what a frame or a distance cannot see (dd, the common chain rotation: chain 1 defines X).
_FIX_PREFERENCE: tuple[str, ...] = (
    tuple(f"{s}_{i}" for s in ("dr2", "Re", "rho") for i in (1, 2, 3))
    + ("dd", "dalpha_1", "dalpha_2", "dalpha_3")
    + tuple(f"{s}_{i}" for s in ("dr1", "da", "dc", "dtheta") for i in (1, 2, 3))
    # the linear Delta (issue 13; no name is shared with the rotary one, whose order is as it
    # was): the tool offset first (dtool_x, dtool_y act exactly as a shift of the three towers,
    # dtool_z as a common endstop error), then tower C's angle (a turn about the vertical;
    # Klipper and RepRapFirmware keep tower C's angle fixed too), then what no firmware holds
    # and a flat bed sees faintly or not at all (tower tilts: a common one acts exactly as
    # endstop differences and a bed tilt; the rods: against the radius, nearly a lateral scale),
    # so that the base set keeps the firmware's factors (endstops, radius, tower angles)
    + ("dtool_x", "dtool_y", "dtool_z", "dangle_3")
    + tuple(f"{s}_{i}" for s in ("tilt_tangential", "tilt_radial", "darm") for i in (1, 2, 3))
    + FRAME_NAMES
)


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
    exact : bool
        The measurements do not see the direction at all: its scaled singular value is below
        :data:`EXACT_RTOL` times the largest (rounding level). False for a direction the rank
        tolerance left out although the measurements see it faintly.
    """

    fixed: str
    coefficients: dict[str, float]
    direction: str
    acts_as: str
    exact: bool = True


@dataclass(frozen=True)
class BlindDirection:
    """A direction of the robot's parameters that moves the tool but hardly changes the measured
    values (after the instrument frame and the kinds' own parameters, a probe's surfaces, take up
    what they can): what these measurements cannot calibrate although it matters.

    Attributes
    ----------
    visibility : float
        RMS change of the measured values (mm) per 1 mm RMS motion of the tool at the measured
        poses (0: invisible; position rows: about 1).
    coefficients : dict of str to float
        The parameter change (mm, rad) that moves the tool by 1 mm RMS at the measured poses.
    direction : str
        Its largest terms as text.
    motion : dict of str to float
        Share of the tool motion (of its mean square) that is a common translation along
        ``x``, ``y``, ``z``, a ``lateral_scale`` (the tool's ``x, z`` multiplied by a factor), a
        ``turn_y`` (a turn about the vertical axis), and ``other``.
    exact : bool
        Exactly invisible: the visibility is below :data:`EXACT_RTOL` times the largest
        visibility of the measurements (rounding level; the readings do not change at all, the
        same bound as the exact rank's). False: nearly invisible (seen, faintly).
    """

    visibility: float
    coefficients: dict[str, float]
    direction: str
    motion: dict[str, float]
    exact: bool = False

    def describe(self) -> str:
        """One line: the visibility (or, for an :attr:`exact` one, that the readings do not
        change at all), the shares of the tool motion and the direction."""
        main = sorted(((v, k) for k, v in self.motion.items()), reverse=True)
        parts = ", ".join(f"{100 * v:.0f}% {k}" for v, k in main if v >= 0.05)
        if self.exact:
            return f"tool motion {parts}, readings unchanged (to rounding): {self.direction}"
        return (f"visibility {self.visibility:.2g} mm per mm of tool motion ({parts}): {self.direction}")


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
        Numerical rank (singular values above ``rtol * max``); of a fit's result
        (``CalibrationResult.identifiability``), the number of parameters it fitted.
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
    blind : tuple of BlindDirection
        The directions of the robot's parameters that move the tool but change the readings by
        less than the blind threshold: the :attr:`invisible` ones (not seen at all) and the
        :attr:`nearly_invisible` ones.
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
    blind: tuple[BlindDirection, ...] = ()

    @property
    def fixed(self) -> list[str]:
        return [d.fixed for d in self.dependencies]

    @property
    def invisible(self) -> tuple[BlindDirection, ...]:
        """The directions of :attr:`blind` the measurements do not see at all (``exact``)."""
        return tuple(b for b in self.blind if b.exact)

    @property
    def nearly_invisible(self) -> tuple[BlindDirection, ...]:
        """The directions of :attr:`blind` the measurements see, but faintly."""
        return tuple(b for b in self.blind if not b.exact)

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
        for b in self.invisible:
            lines.append(f"  invisible: {b.describe()}")
        for b in self.nearly_invisible:
            lines.append(f"  nearly invisible: {b.describe()}")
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
            "invisible": [
                {"visibility_mm_per_mm": b.visibility, "direction": b.direction, "motion_share": b.motion,
                 "coefficients": b.coefficients}
                for b in self.invisible
            ],
            "nearly_invisible": [
                {"visibility_mm_per_mm": b.visibility, "direction": b.direction, "motion_share": b.motion,
                 "coefficients": b.coefficients}
                for b in self.nearly_invisible
            ],
        })


def _fmt_coef(c: float) -> str:
    r = round(c)
    # a whole coefficient printed as such; a tiny one (|c| < 1e-6, kept above the 1e-7 cut) is
    # not a zero: written out, never as "0 name"
    if r != 0 and abs(c - r) < 1e-6 * max(1.0, abs(c)):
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


#: How strongly a linear Delta's base set keeps each parameter (issue 13), by source prefix: the
#: firmware's factors (endstops, radius, tower angles) first, then the rods, the tower tilts
#: (a common tilt acts exactly as endstop differences and a bed tilt), the tool offset last
#: (it acts exactly as a shift of the towers and a common endstop error); tower C's angle
#: (a turn about the vertical) below the other angles. Parameters of the frame and of the
#: measurement kinds (a probe's surfaces) are kept before all.
_LINEAR_KEEP: dict[str, float] = {"dendstop": 4.0, "dradius": 4.0, "dangle": 4.0, "darm": 2.0,
                                  "tilt_radial": 1.0, "tilt_tangential": 1.0, "dtool": 0.5}


def _keep_weights(family, names: Sequence[str]) -> NDArray[np.float64] | None:
    """Weights of :func:`_analyse`'s pivoted base selection for ``names`` of a robot of
    ``family``: None for the rotary Delta (its fixed preference order, as it always was)."""
    from ._family import is_rotary

    if family is None or is_rotary(family):
        return None
    robot = set(parameter_candidates(False, family=family))
    out = []
    for n in names:
        if n not in robot:
            out.append(8.0)
        elif n == "dangle_3":
            out.append(2.0)
        else:
            out.append(next((w for k, w in _LINEAR_KEEP.items() if n.startswith(k)), 1.0))
    return np.array(out)


def _pivoted_order(A: NDArray[np.float64], keep: NDArray[np.float64], count: int, guard: float = 0.1,
                   first: Sequence[int] = (), floor: float = 0.0) -> list[int]:
    """Up to ``count`` columns of ``A (m, p)`` in the order a column-pivoted Gram-Schmidt
    chooses them: ``first`` (forced, in order), then each step the column of the highest
    ``keep`` among those whose remaining norm (after removing the chosen columns' span) is at
    least ``guard`` times the largest, ties to the larger norm; it stops when no remaining norm
    is above ``floor``. On a column-scaled Jacobian the remaining norm is how much a parameter
    is seen beyond the parameters chosen before it: the most visible first."""
    R = A.copy()
    chosen: list[int] = []
    pending = list(first)
    while len(chosen) < count:
        norms = np.linalg.norm(R, axis=0)
        norms[chosen] = 0.0
        if pending:
            j = pending.pop(0)
            if not norms[j] > floor:  # a forced column the chosen ones already explain
                continue
        else:
            top = norms.max()
            if not top > floor:
                break
            eligible = np.flatnonzero(norms >= guard * top)
            j = int(eligible[np.lexsort((-norms[eligible], -keep[eligible]))[0]])
        chosen.append(j)
        q = R[:, j] / norms[j]
        R = R - np.outer(q, q @ R)
    return chosen


def _pivoted_base(V: NDArray[np.float64], keep: NDArray[np.float64], guard: float = 0.1) -> list[int]:
    """The columns of ``V (rank, p)`` (an orthonormal basis of the scaled row space) to fix: a
    column-pivoted Gram-Schmidt choosing ``rank`` base columns (:func:`_pivoted_order`), each
    step the column of the highest ``keep`` among those whose remaining norm is at least
    ``guard`` times the largest (so a strict preference never buys an ill-conditioned base),
    ties to the larger norm."""
    chosen = _pivoted_order(V, keep, V.shape[0], guard)
    return [i for i in range(V.shape[1]) if i not in chosen]


def _trimmed_base(Js: NDArray[np.float64], fixed_idx: list[int], keep: NDArray[np.float64],
                  floor: float) -> list[int]:
    """``fixed_idx`` and more: while the base columns of the scaled Jacobian ``Js`` have a
    singular value at or below ``floor`` (the rank tolerance times the largest singular value of
    every candidate), fix the base parameter with the largest share in that weakest direction
    (divided by its ``keep``: the least kept first). A base chosen by rank alone can hold such a
    direction (a column subset is worse conditioned than the whole), and its fit is then noise:
    on a flat bed the rods against the radius (issue 13 follow-up; benchmarks/probe_fit_rtol.py)."""
    p = Js.shape[1]
    fixed = list(fixed_idx)
    while len(fixed) < p:
        base = [i for i in range(p) if i not in fixed]
        _, sb, vt = np.linalg.svd(Js[:, base], full_matrices=False)
        if sb[-1] > floor:
            break
        fixed.append(base[int(np.argmax(np.abs(vt[-1]) / keep[base]))])
    return fixed


def _analyse(Jw: NDArray[np.float64], scale: NDArray[np.float64], names: list[str], rtol: float,
             what: str, keep: NDArray[np.float64] | None = None,
             fixed: Sequence[str] | None = None, trim: bool = False) -> Identifiability:
    """Identifiability from the weighted Jacobian over ``names`` and their position effects.

    ``keep`` (None: the fixed preference order :data:`_FIX_PREFERENCE`) chooses the base set by
    a column-pivoted QR of the scaled row space with each column weighted by ``keep`` (a
    subset selection: the base is as well conditioned as the rank allows, heavier columns
    first), for families whose faint directions a preference order would split badly.

    ``fixed`` (names of ``names``) imposes the fixed parameters instead (the base set a fit
    chose at its start, analysed at its solution): the rank is then ``len(names) - len(fixed)``,
    the null space the weakest ``len(fixed)`` directions, and every dependency is written in the
    base parameters, so that no dependency names a parameter of the base.

    ``trim`` (with ``keep``: the base :func:`calibrate` fits) also fixes the base parameters of
    any direction of the chosen base whose singular value is below the tolerance
    (:func:`_trimmed_base`); the rank is then the trimmed base's size."""
    p = len(names)
    safe = np.where(scale > 0, scale, 1.0)
    Js = Jw / safe
    if Js.shape[0] == 0:
        sv, Vt = np.zeros(0), np.eye(p)
    else:
        _, sv, Vt = np.linalg.svd(Js, full_matrices=Js.shape[0] < p)
    smax = sv[0] if sv.size and sv[0] > 0 else 1.0
    rank = int(np.sum(sv > rtol * smax)) if fixed is None else p - len(fixed)
    sv_full = np.concatenate([sv, np.zeros(p - sv.size)]) if sv.size < p else sv[:p]
    N = Vt[rank:].T  # scaled null basis (p, k), orthonormal
    k = N.shape[1]
    fixed_idx: list[int] = [] if fixed is None else [names.index(n) for n in fixed]
    if fixed is None and keep is not None and k and rank:
        fixed_idx = _pivoted_base(Vt[:rank], keep)
        if trim:
            fixed_idx = _trimmed_base(Js, fixed_idx, keep, rtol * smax)
        if len(fixed_idx) > k:  # the base had a direction below the tolerance: one less rank each
            rank = p - len(fixed_idx)
            N = Vt[rank:].T
            k = N.shape[1]
    order = [] if fixed is not None or keep is not None and rank else (
        [n for n in _FIX_PREFERENCE if n in names] + [n for n in names if n not in _FIX_PREFERENCE])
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
        try:
            Nn = N @ np.linalg.inv(N[fixed_idx])  # scaled, 1 at its fixed parameter
        except np.linalg.LinAlgError:
            # an imposed fixed set that does not complement the solution's null space (rare):
            # the least-squares directions, not a failure
            Nn = N @ np.linalg.pinv(N[fixed_idx])
        # a direction the rows do not see at all (rounding level, as the exact rank) or faintly
        seen = (np.linalg.norm(Js @ Nn, axis=0) / np.maximum(np.linalg.norm(Nn, axis=0), 1e-300)
                if Js.shape[0] else np.zeros(k))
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
            deps.append(Dependency(fname, coefs, direction, acts, bool(seen[j] <= EXACT_RTOL * smax)))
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


def _held(meas: Measurements) -> list[str]:
    """The kinds' own parameters held at their start values, not candidates of any fit: a
    level surface's tilts (:attr:`~deltacomp.calibration.ProbeSetup.level`), as each kind's
    :meth:`~deltacomp.calibration.kinds.MeasurementKind.held_nuisance` names them."""
    out: list[str] = []
    for b in meas.rows:
        out += list(b.kind.held_nuisance(b))
    return out


def _what(meas: Measurements) -> str:
    """``'the measured positions and distances'``: the kinds of the rows."""
    return "the measured " + _and([k.plural for k in meas.kinds]) if meas.rows else "the measurements"


def identifiability(
    robot: DeltaRobot,
    measurements: Measurements,
    names: str | Iterable[str] | None = None,
    *,
    frame: bool = False,
    rtol: float = 1e-8,
    blind_threshold: float = 0.01,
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
    blind_threshold : float
        :attr:`Identifiability.blind` lists the directions of the robot's parameters whose
        visibility (RMS change of the measured values per 1 mm RMS tool motion at the measured
        poses) is below this (default 0.01: 1 mm of tool motion changes the readings by less
        than 10 um). Exactly unidentifiable directions that do not move the tool (``r1`` against
        ``r2``) are not listed: they do not matter.
    """
    model = _make_model(robot, measurements, frame)
    full = _start_vector(robot, model, measurements)
    fam = model.family
    cand0 = resolve_names(names, frame=frame, family=fam) or parameter_candidates(frame, family=fam)
    # a kind's own parameters (a probe's surfaces) are always candidates: they are part of the
    # measurement model, not a choice of what to calibrate (but for those it holds: a level bed)
    held = _held(measurements)
    cand = list(cand0) + [n for n in model.nuisance_names() if n not in held]
    idx = [model.full_names().index(n) for n in cand]
    Jw = model.jacobian(full)[:, idx]
    scale = model.position_effect(full)[idx]
    idf = _analyse(Jw, scale, cand, rtol, _what(measurements), _keep_weights(fam, cand))
    return replace(idf, blind=_blind_directions(model, full, cand0, blind_threshold))


def _blind_directions(model, full: NDArray[np.float64], names: Sequence[str],
                      threshold: float) -> tuple[BlindDirection, ...]:
    """The directions of the robot's parameters among ``names`` (the frame's and the kinds' own
    parameters take up what they can) that move the tool at the measured poses but change the
    measured values by less than ``threshold`` mm per mm RMS tool motion: the generalised
    singular directions of the measurement Jacobian against the tool-motion Jacobian."""
    robot_set = set(parameter_candidates(False, family=model.family))
    robot_names = [n for n in names if n in robot_set]
    # a clearance term or the platform radius acts exactly as its twin (Re as da, rho as dc, dr2
    # as -dr1): the twin alone stands for both in the directions
    twins = {"Re": "da", "rho": "dc", "dr2": "dr1"}
    robot_names = [n for n in robot_names
                   if not (n.split("_")[0] in twins and n.replace(n.split("_")[0], twins[n.split("_")[0]], 1) in robot_names)]
    all_names = model.full_names()
    ridx = [all_names.index(n) for n in robot_names]
    T, Jt = model.tool(full)
    fr = model.frame(full)
    blocks = model._block_jacobians(T, Jt, fr, full)
    J = np.concatenate([b.reshape(-1, model.n_full) for b in blocks])  # unweighted, mm per unit
    if not ridx or not len(J):
        return ()
    Jr = J[:, ridx]
    held = set(_held(model.meas))  # held at their start (a level bed's tilts): they absorb nothing
    others = [i for i, n in enumerate(all_names)
              if i not in ridx and n not in robot_set and n not in held]
    if others:
        # what the frame's and the kinds' own parameters can absorb is invisible too
        Jn = J[:, others]
        U, sn, _ = np.linalg.svd(Jn, full_matrices=False)
        Q = U[:, sn > 1e-10 * (sn[0] if sn.size else 1.0)]
        Jr = Jr - Q @ (Q.T @ Jr)
    P = len(T)
    G = Jt[:, :, ridx].reshape(-1, len(ridx))
    _, sg, Vg = np.linalg.svd(G, full_matrices=False)
    keep = sg > 1e-9 * sg[0]
    W = Vg[keep].T / sg[keep]  # parameter directions of unit tool motion (|G W c| = |c|)
    A = Jr @ W
    _, sa, Va = np.linalg.svd(A, full_matrices=A.shape[0] < A.shape[1])  # Va is all that is used: (k, k)
    sa = np.concatenate([sa, np.zeros(W.shape[1] - sa.size)])
    vis = sa * math.sqrt(P / len(J))
    x, z = T[:, 0], T[:, 2]
    zero = np.zeros(P)
    basis = {"x": np.stack([np.ones(P), zero, zero], -1), "y": np.stack([zero, np.ones(P), zero], -1),
             "z": np.stack([zero, zero, np.ones(P)], -1), "lateral_scale": np.stack([x, zero, z], -1),
             "turn_y": np.stack([z, zero, -x], -1)}
    B = np.stack([b.ravel() for b in basis.values()], axis=1)
    Qb, Rb = np.linalg.qr(B)
    Qb = Qb * (np.abs(np.diag(Rb)) > 1e-9 * np.abs(Rb).max())  # a degenerate motion (all x = z = 0): no share
    # not seen at all: below the exact rank's bound relative to the best-seen direction (the
    # rounding level of the readings), the same bound as Dependency.exact
    exact_below = EXACT_RTOL * (float(vis.max()) if vis.size else 0.0)
    out = []
    for j in np.argsort(vis):
        if vis[j] >= threshold:
            break
        v = W @ Va[j]
        v = v * math.sqrt(P) / max(np.linalg.norm(G @ v), 1e-300)  # 1 mm RMS tool motion
        dT = G @ v
        # shares of orthogonalised motions, in this order (a lateral scale beyond the translation
        # it shares on an off-centre patch): they sum to 1 with "other"
        tot = float(dT @ dT)
        proj = Qb.T @ dT
        motion = {k: float(proj[i] ** 2 / tot) for i, k in enumerate(basis)}
        motion["other"] = float(max(0.0, 1.0 - proj @ proj / tot))
        coefs = {n: float(c) for n, c in zip(robot_names, v)}
        effect = model.position_effect(full)[ridx]
        order = np.argsort(-np.abs(v * effect))
        big = [k for k in order[:6] if abs(v[k] * effect[k]) >= 0.1 * abs(v[order[0]] * effect[order[0]])]
        text = " ".join(f"{'+' if v[k] >= 0 else '-'} {abs(v[k]):.3g} {robot_names[k]}" for k in big).lstrip("+ ")
        out.append(BlindDirection(float(vis[j]), coefs, text, motion, bool(vis[j] <= exact_below)))
    return tuple(out)
