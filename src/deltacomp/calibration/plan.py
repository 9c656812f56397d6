"""Measurement planning: D- or E-optimal poses (:func:`plan_poses`) and pose pairs
(:func:`plan_pairs`) chosen among random candidates by greedy selection and Fedorov exchange,
compared with random sets of as many candidates."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from ..exceptions import ParameterError
from ..geometry import DeltaRobot
from ._json import _json_safe
from ._family import without_limits
from .identify import Identifiability, _analyse, _held, _keep_weights, identifiability
from .kinds import DEFAULT_SURFACE, PROBE, ProbeSetup
from .measurements import Measurements
from .model import _Model, parameter_candidates, resolve_names
from .poses import Workspace, random_pairs, random_poses

__all__ = ["PosePlan", "PairPlan", "plan_poses", "plan_pairs", "plan_probe"]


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
    surfaces : tuple of str
        For a probe plan (:func:`plan_probe`): the surface of each point (empty otherwise).
    """

    theta: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    points: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    surfaces: tuple[str, ...] = ()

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
    """The identification rows of every candidate measurement (the rows of one kind),
    ``(n_candidates, k, p)`` (k: the kind's equations per row, 3 for positions, 1 for distances),
    scaled by the parameters' RMS position effect, for the base parameter set found on all
    candidates (or the explicit ``fit``, which must be identifiable); checks that ``n``
    measurements give more equations than parameters."""
    (kind,) = meas.kinds
    what, k, unit = kind.plural, kind.n_equations, kind.plan_unit
    model = _Model(robot, meas, np.eye(3) if frame else None)
    full = np.concatenate([robot.errors.as_vector(), np.zeros(6 if frame else 0), model.nuisance_start(robot)])
    explicit = resolve_names(fit, frame=frame, family=robot)
    held = set(_held(meas))  # a level surface's tilts: held at their start, not fitted
    names = (explicit or parameter_candidates(frame, family=robot)) + [
        n for n in model.nuisance_names() if n not in held]
    idx = [model.full_names().index(name) for name in names]
    Jfull = model.jacobian(full)[:, idx]
    scale = model.position_effect(full)[idx]
    # the base set the fit will use: at the kind's own tolerance (a probe's faint directions out)
    rtol = 1e-8 if kind.frame_pose is not None else max(1e-8, kind.fit_rtol)
    idf_all = _analyse(Jfull, scale, names, rtol, f"the measured {what}", _keep_weights(robot, names))
    if explicit is not None and not idf_all.full_rank:
        raise ParameterError(
            f"the chosen parameters cannot all be identified from {what}: "
            + "; ".join(f"{d.direction} ({d.acts_as})" for d in idf_all.dependencies)
        )
    base = list(idf_all.base)
    p = len(base)
    if k * n <= p:
        each = f"{k} equation" + ("s" if k != 1 else "")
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


def plan_probe(
    robot: DeltaRobot,
    n: int = 30,
    *,
    bed_radius_mm: float,
    bed_y_mm: float | None = None,
    surfaces: Mapping[str, float] | None = None,
    setup: ProbeSetup | None = None,
    fit: str | Iterable[str] | None = None,
    criterion: str = "D",
    n_candidates: int = 2000,
    n_random: int = 50,
    noise_mm: float = 0.01,
    seed: int | None = 0,
    exchange_passes: int = 3,
) -> PosePlan:
    """Choose ``n`` probe points on flat surfaces: the planner of :func:`plan_poses` on probe rows.

    Candidates are ``n_candidates`` points uniform on the disc of radius ``bed_radius_mm`` at the
    bed's height ``bed_y_mm`` (internal frame, Y up; default: the lowest height of the default
    workspace, for a linear Delta its bed, y = 0: the printer frame's z = 0) and on each
    other surface: ``surfaces`` (name to height above the bed, mm; their heights unknown to the
    fit) and ``setup.surface_offsets`` (gauge blocks of known height). The candidates are spread
    evenly over the surfaces; the nominal inverse gives their poses (unreachable ones dropped).
    The surfaces' heights and tilts are part of the design (they are fitted with the robot).
    """
    if criterion not in ("D", "E"):
        raise ParameterError(f"criterion: expected 'D' or 'E', got {criterion!r}")
    if not (bed_radius_mm > 0 and math.isfinite(bed_radius_mm)):
        raise ParameterError(f"bed_radius_mm: expected a positive number of mm, got {bed_radius_mm!r}")
    rng = np.random.default_rng(seed)
    _check_plan_size(n, n_candidates, "probe points")
    setup = setup or ProbeSetup()
    # a linear Delta's bed is its frame's z = 0 (internal y = 0), not its bed limit min_z
    rotary = getattr(robot.family, "name", "rotary") == "rotary"
    y0 = (Workspace.default(robot).y_min_mm if rotary else 0.0) if bed_y_mm is None else float(bed_y_mm)
    heights = {setup.reference: 0.0, **dict(setup.surface_offsets), **dict(surfaces or {})}
    names = list(heights)
    k = rng.permutation(np.arange(n_candidates) % len(names))
    r = bed_radius_mm * np.sqrt(rng.uniform(0.0, 1.0, n_candidates))
    phi = rng.uniform(0.0, 2.0 * np.pi, n_candidates)
    y = y0 + np.array([heights[s] for s in names])[k]
    pts = np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=-1)
    nominal = without_limits(robot.nominal())  # a bed at the bed limit (a linear Delta's min_z)
    theta = nominal.inverse(pts, unreachable="nan")
    ok = np.isfinite(theta).all(-1)
    if ok.sum() < n:
        where, option = (f"y {y0:g}", "--bed-y-mm") if rotary else (f"z {y0:g}", "--bed-z-mm")
        raise ParameterError(f"only {int(ok.sum())} of {n_candidates} candidate probe points on the bed "
                             f"(radius {bed_radius_mm:g} mm at {where} mm) are reachable; a smaller "
                             f"--bed-radius-mm or another {option}")
    theta, pts, k = theta[ok], pts[ok], k[ok]
    tags = [names[i] for i in k]
    meas_c = Measurements(rows=[PROBE.rows(theta, surface=tags, setup=setup)])
    Jc, base = _candidate_rows(robot, meas_c, False, fit, n)
    sel = _optimal_design(Jc, n, criterion, exchange_passes)
    idf = identifiability(robot, Measurements(rows=[meas_c.rows[0].select(sel)]),
                          [b for b in base if b in parameter_candidates(False, family=robot)])
    return PosePlan(theta=theta[sel], points=pts[sel], surfaces=tuple(tags[i] for i in sel),
                    **_design_stats(Jc, sel, criterion, base, idf, n_random, noise_mm, rng))
