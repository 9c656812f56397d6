"""The arrays the kinematics work on: effective per-chain parameters and the kernels' table.

The bottom of the package with :mod:`deltacomp.parameters` and :mod:`deltacomp.backends`:
NumPy only, so that geometry, kinematics and the compiled kernels all import from here and
never from each other in a cycle.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .exceptions import ShapeError

__all__ = ["ChainArrays", "NPAR", "param_table", "FORWARD_RTOL", "FORWARD_ROUNDING"]


class ChainArrays(NamedTuple):
    """Effective (actual) per-chain parameters as arrays, the input of the kinematic kernels.

    Every field broadcasts against a trailing chain axis of length 3: shape ``(..., 3)``
    (``D`` may be ``(..., 1)``). Leading dimensions let one call evaluate many robots at once.

    Attributes
    ----------
    r1, r2, a, c : ndarray, (..., 3), mm
        Effective fixed/moving platform radius, driving and driven arm length of each chain.
    alpha : ndarray, (..., 3), rad
        Effective chain angle about Y.
    dtheta : ndarray, (..., 3), rad
        Driving error (actual arm angle minus commanded).
    D : ndarray, (..., 1), mm
        Effective tool offset below the platform centre, ``d + dd``.
    """

    r1: NDArray[np.float64]
    r2: NDArray[np.float64]
    a: NDArray[np.float64]
    c: NDArray[np.float64]
    alpha: NDArray[np.float64]
    dtheta: NDArray[np.float64]
    D: NDArray[np.float64]


#: A forward solution is returned only if its rounding-error bound is at most this times c_1
#: (4e-7 mm for the paper's c = 400 mm); see :func:`_reference_solve_forward`.
FORWARD_RTOL = 1e-9
#: Rounding allowed in each sphere centre and radius, in units of eps times the problem's size L.
FORWARD_ROUNDING = 8.0

#: Number of parameters per chain of the kernels' parameter table, see :func:`param_table`.
NPAR = 9


def param_table(chains: ChainArrays) -> NDArray[np.float64]:
    """The compiled kernels' parameter table of ``chains``: shape ``(..., 3, NPAR)`` float64.

    Per chain: ``cos alpha, sin alpha, r2 - r1, a, c, dtheta, D, a^2, c^2`` (mm, rad, mm^2).

    Raises
    ------
    ShapeError
        The fields do not broadcast to ``(..., 3)``.
    """
    f = [np.asarray(v, dtype=np.float64) for v in chains]
    try:
        shape = np.broadcast_shapes(*(v.shape for v in f), (3,))
    except ValueError:
        raise ShapeError(
            "chains: fields must broadcast to (..., 3); got shapes "
            + ", ".join(f"{n} {v.shape}" for n, v in zip(ChainArrays._fields, f))
        ) from None
    if shape[-1] != 3:
        raise ShapeError(f"chains: fields must broadcast to (..., 3), got {shape}")
    r1, r2, a, c, alpha, dtheta, D = f
    out = np.empty(shape + (NPAR,))
    out[..., 0] = np.cos(alpha)
    out[..., 1] = np.sin(alpha)
    out[..., 2] = r2 - r1
    out[..., 3] = a
    out[..., 4] = c
    out[..., 5] = dtheta
    out[..., 6] = D
    out[..., 7] = a * a
    out[..., 8] = c * c
    return out
