"""Result types of the Monte Carlo: :class:`MonteCarloResult`, the kinematic reliability
(:class:`Reliability`) and the sources' shares of the variance (:class:`SourceShares`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .linear import LinearPrediction
from .streaming import LogHistogram

__all__ = ["QUANTITIES", "Reliability", "SourceShares", "MonteCarloResult"]

#: Quantities of the statistics: signed errors per direction and the error length, mm.
QUANTITIES: tuple[str, ...] = ("dx", "dy", "dz", "length")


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
    """Each input's share of the error variance (see :mod:`deltacomp.tolerance`).

    Attributes
    ----------
    names : list of str
        The inputs (the registry's vector), ``'dr1_1' ... 'rho_3', 'dd'``.
    mc : ndarray, (N_PARAMS, 4)
        Monte Carlo first-order indices for x, y, z and the error vector (NaN for fixed inputs
        and when there are too few samples).
    linear : ndarray, (N_PARAMS, 4)
        The linear model's decomposition (exact for the linear model).
    input_std : ndarray, (N_PARAMS,)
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
