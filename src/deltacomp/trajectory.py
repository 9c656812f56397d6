"""Trajectories: the paper's section 5 test path."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .exceptions import DeltaCompError

__all__ = ["paper_trajectory", "paper_times"]


def paper_times(step_s: float = 0.1, duration_s: float = 3.0) -> NDArray[np.float64]:
    """Sample times ``0, step, ..., duration`` s (the end included when it falls on the grid)."""
    if not (np.isfinite(step_s) and step_s > 0):
        raise DeltaCompError(f"step: must be a positive number of seconds, got {step_s}")
    if not (np.isfinite(duration_s) and duration_s >= 0):
        raise DeltaCompError(f"duration: must be >= 0 s, got {duration_s}")
    n = int(np.floor(duration_s / step_s + 1e-9))
    return np.arange(n + 1) * step_s


def paper_trajectory(t_s) -> NDArray[np.float64]:
    """Section 5: ``x = 30 sin(120 deg t)``, ``y = -500 - 20 t``, ``z = 30 - 30 cos(120 deg t)``.

    Parameters
    ----------
    t_s : array_like, (...), s

    Returns
    -------
    ndarray, (..., 3), mm
    """
    t = np.asarray(t_s, dtype=float)
    w = np.radians(120.0)
    return np.stack([30.0 * np.sin(w * t), -500.0 - 20.0 * t, 30.0 - 30.0 * np.cos(w * t)], axis=-1)
