"""The arrays the kinematics work on: effective per-chain parameters and the kernels' table.

The bottom of the package with :mod:`deltacomp.parameters` and :mod:`deltacomp.backends`:
NumPy only, so that geometry, kinematics and the compiled kernels all import from here and
never from each other in a cycle.
"""

from __future__ import annotations

import sys
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .exceptions import ArrayTypeError, DeltaCompError, ShapeError

__all__ = ["ChainArrays", "NPAR", "param_table", "FORWARD_RTOL", "FORWARD_ROUNDING",
           "THETA_LIMIT", "ArrayTypeError", "as_real_array"]


# dtype kinds NumPy would turn into float64 silently or by parsing, and what to call them
_KIND_NAMES = {"c": "complex numbers", "U": "strings", "S": "byte strings",
               "O": "Python objects", "b": "booleans", "M": "dates", "m": "time differences",
               "V": "structured records"}


def is_masked_array(x: object) -> bool:
    """Whether ``x`` is a NumPy masked array. A masked array exists only once numpy.ma is
    imported: asking ``np.ma`` before would import it (~8-10 ms of every command's start-up)."""
    return "numpy.ma" in sys.modules and isinstance(x, np.ma.MaskedArray)


def as_real_array(x: object, name: str) -> NDArray[np.float64]:
    """``x`` as a float64 array, refusing what ``np.asarray(x, dtype=float)`` would accept
    wrongly: complex values (the imaginary part would be dropped), strings (they would be
    parsed), booleans, objects, and masked arrays with masked values (the mask would be
    ignored). Integer and float dtypes of any size are converted.

    Raises
    ------
    ArrayTypeError
        One line naming ``name`` and the dtype.
    ShapeError
        ``x`` is a ragged nested sequence.
    """
    if type(x) is not np.ndarray:
        if is_masked_array(x):
            nmask = int(np.ma.getmaskarray(x).sum())
            if nmask:
                raise ArrayTypeError(
                    f"{name}: a masked array with {nmask} masked value(s) (the mask would be "
                    f"ignored); pass x.filled(np.nan) to mark them as missing")
            x = np.ma.getdata(x)
        try:
            x = np.asarray(x)
        except (ValueError, TypeError):  # ragged nested lists
            raise ShapeError(f"{name}: not a rectangular array of numbers (nested sequences "
                             f"of different lengths)") from None
    kind = x.dtype.kind
    if kind not in "fiu":
        what = _KIND_NAMES.get(kind, f"dtype kind {kind!r}")
        raise ArrayTypeError(f"{name}: expected real numbers (a float or integer array), got "
                             f"dtype {x.dtype} ({what})")
    return x.astype(np.float64, copy=False)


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

#: Largest driving angle magnitude (rad) the forward kinematics accepts: 2**19 rad (83,443
#: turns). An angle is a float, so its own spacing moves the elbow: at 2**19 rad the spacing is
#: 1.2e-10 rad, 2.3e-8 mm at the end of a 200 mm arm, 6 % of the forward's accuracy bound
#: (FORWARD_RTOL * c = 4e-7 mm for the paper's robot); at 1e7 rad it is 93 % of it, and at
#: 1.7e306 rad (1e308 deg) the spacing is 2**965 rad, so the value says nothing about the
#: angle. No drive turns that far; such a value is a unit or data error, and the forward refuses
#: it (reason 5) instead of returning a point. It is also the range of the kernels' polynomial
#: sine (``_fast.SINCOS_LIMIT``), so every accepted pose takes their vectorised path.
THETA_LIMIT = 2.0**19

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
