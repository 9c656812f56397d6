"""Simulated measurements of a known robot (exact forward kinematics, normal noise, optional
outliers and instrument frame), for tests, examples and benchmarks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..exceptions import ParameterError
from ..geometry import DeltaRobot
from ..kinematics import as_batch3
from .frame import InstrumentFrame
from .measurements import Measurements

__all__ = ["SimulatedMeasurements", "simulate_positions", "simulate_distances"]


@dataclass(frozen=True)
class SimulatedMeasurements:
    """Synthetic measurements and what went into them.

    Attributes
    ----------
    measurements : Measurements
    true_positions_mm : ndarray, (n, 3) or (m, 2, 3)
        Exact tool positions of the actual robot (instrument frame for positions).
    outlier_rows : ndarray of int
        0-based rows replaced by outliers.
    """

    measurements: Measurements
    true_positions_mm: NDArray[np.float64]
    outlier_rows: NDArray[np.int64]


def _outliers(rng: np.random.Generator, n: int, fraction: float) -> NDArray[np.int64]:
    if not 0.0 <= fraction < 1.0:
        raise ParameterError(f"outlier fraction must be in [0, 1), got {fraction}")
    k = int(round(fraction * n))
    return np.sort(rng.choice(n, k, replace=False)) if k else np.zeros(0, np.int64)


def simulate_positions(
    robot: DeltaRobot,
    theta: ArrayLike,
    *,
    noise_mm: float = 0.01,
    rng: np.random.Generator | int | None = None,
    outlier_fraction: float = 0.0,
    outlier_mm: tuple[float, float] = (2.0, 8.0),
    frame: InstrumentFrame | None = None,
) -> SimulatedMeasurements:
    """Position measurements of the actual ``robot`` at commanded ``theta (n, 3)`` rad: exact
    forward kinematics, optionally moved into an instrument ``frame``, plus normal noise of
    ``noise_mm`` per coordinate; ``outlier_fraction`` of the rows get an extra error of a random
    direction and a length uniform in ``outlier_mm``."""
    rng = np.random.default_rng(rng)
    th = as_batch3(theta, "theta").reshape(-1, 3)
    T = robot.forward(th)
    if frame is not None:
        T = frame.apply(T)
    m = T + rng.normal(0.0, noise_mm, T.shape)
    rows = _outliers(rng, len(th), outlier_fraction)
    if rows.size:
        d = rng.normal(size=(rows.size, 3))
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        m[rows] += d * rng.uniform(*outlier_mm, rows.size)[:, None]
    sigma = np.full(len(th), noise_mm) if noise_mm > 0 else None
    return SimulatedMeasurements(Measurements.from_positions(th, m, sigma), T, rows)


def simulate_distances(
    robot: DeltaRobot,
    theta_a: ArrayLike,
    theta_b: ArrayLike,
    *,
    noise_mm: float = 0.01,
    rng: np.random.Generator | int | None = None,
    outlier_fraction: float = 0.0,
    outlier_mm: tuple[float, float] = (2.0, 8.0),
) -> SimulatedMeasurements:
    """Distance measurements between the tool positions of the actual ``robot`` at ``theta_a``
    and ``theta_b`` (rad), with normal noise ``noise_mm`` and optional outliers (a signed error of
    a length uniform in ``outlier_mm``)."""
    rng = np.random.default_rng(rng)
    ta = as_batch3(theta_a, "theta_a").reshape(-1, 3)
    tb = as_batch3(theta_b, "theta_b").reshape(-1, 3)
    if ta.shape != tb.shape:
        raise ParameterError(f"theta_a and theta_b: shapes {ta.shape} and {tb.shape} differ")
    TA, TB = robot.forward(ta), robot.forward(tb)
    d = np.linalg.norm(TA - TB, axis=-1) + rng.normal(0.0, noise_mm, len(ta))
    rows = _outliers(rng, len(ta), outlier_fraction)
    if rows.size:
        d[rows] += rng.choice([-1.0, 1.0], rows.size) * rng.uniform(*outlier_mm, rows.size)
    sigma = np.full(len(ta), noise_mm) if noise_mm > 0 else None
    return SimulatedMeasurements(Measurements.from_distances(ta, tb, d, sigma),
                                 np.stack([TA, TB], axis=1), rows)
