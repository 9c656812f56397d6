"""Kinematics of the rotary Delta robot in the paper's frame (reference NumPy implementation).

Frame (Shang et al., section 2): origin O at the fixed platform centre, X toward joint A_1, Y up
(the platform works at negative y), chain i rotated about Y by ``alpha_i``. All lengths in mm,
all angles in rad. Every function is batched: ``points (..., 3)``, ``theta (..., 3)``; robot
parameters come as :class:`~deltacomp.geometry.ChainArrays` whose fields broadcast against a
trailing chain axis, so leading dimensions can also index many robots.

Derivation (checked against eqs. 3-6 in ``tests/test_kinematics.py``)
-------------------------------------------------------------------
Composing Table 1 (with the row-2 typo corrected to ``1T2 = M(x, a) R(z, th1) R(z, -th2)``)
gives the tool point N of chain i, eq. (6)::

    p = R_y(alpha_i) [r1 - r2 + a cos th1 + c cos th2 cos th3,
                      -a sin th1 - c sin th2 cos th3 - d,
                      -c sin th3]

where ``R_y(alpha) (x', y, z') = (x' cos alpha + z' sin alpha, y, -x' sin alpha + z' cos alpha)``.
Rotating the target into the chain's plane (eq. 4), ``t_x = x cos a - z sin a``,
``t_y = y + d``, ``t_z = x sin a + z cos a``, the unknowns separate:
``th3 = asin(-t_z / c)``, and with ``k0 = t_x - r1 + r2``, ``b0 = c cos th3`` the elbow
condition ``(k0 - a cos th1)^2 + (t_y + a sin th1)^2 = b0^2`` is the paper's quadratic in
``tan(th1 / 2)``. We solve the same equation in the equivalent, better conditioned form
``k0 cos th1 - t_y sin th1 = E / a`` with ``E = (k0^2 + a^2 + t_y^2 - b0^2) / 2``, i.e.
``th1 = -atan2(t_y, k0) -+ acos(E / (a hypot(k0, t_y)))``; the minus sign is the paper's branch
(elbow outward: 40.54 deg at (0, -500, 0) instead of 139.46 deg).

Forward kinematics intersects the three spheres of radius ``c_i`` around the elbows (shifted by
the platform radius and the tool offset) in closed form and keeps the solution below the plane of
the elbows (the working branch).

Backends
--------
:func:`solve_inverse`, :func:`solve_forward` (and the robot methods built on them) run the
compiled kernels of :mod:`deltacomp._fast` when numba can be imported, else the NumPy functions
``_reference_solve_inverse`` / ``_reference_solve_forward`` of this module, which are the
reference the kernels are tested against (1e-12 rad, 1e-9 mm, identical reason codes).
:func:`backend` tells which is in use; ``with backend("numpy"):`` selects the NumPy path for
a block (per thread and task, :mod:`deltacomp.backends`), the environment variable
``DELTACOMP_NO_NUMBA=1`` for the process. See ``docs/performance.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import backends as _backends
from .exceptions import ShapeError, UnreachableError
from ._chains import (FORWARD_ROUNDING, FORWARD_RTOL, NPAR, THETA_LIMIT, ArrayTypeError,
                      ChainArrays, as_real_array, param_table)

__all__ = [
    "REASONS",
    "FORWARD_REASONS",
    "FORWARD_RTOL",
    "THETA_LIMIT",
    "ArrayTypeError",
    "InverseResult",
    "ForwardResult",
    "Conditioning",
    "as_batch3",
    "rot",
    "trans",
    "dh_chain",
    "chain_point_closed_form",
    "solve_inverse",
    "inverse",
    "solve_forward",
    "forward",
    "elbow_centres",
    "loop_vectors",
    "loop_jacobian",
    "conditioning",
    "pose_conditioning",
    "conditioning_from_loops",
    "amplification_from_loops",
    "Amplification",
    "amplification",
    "pose_amplification",
    "DEFAULT_MAX_AMPLIFICATION",
    "backend",
    "set_backend",
    "NPAR",
    "param_table",
    "robot_inverse",
    "robot_forward",
    "robot_solve_inverse",
    "robot_solve_forward",
]

#: Reason codes of the per-chain ``reason`` arrays of inverse results.
REASONS = {
    0: "reachable",
    1: "out of the chain's plane reach: |t_z| > c (the point is farther than the driven arm "
    "from the plane of the driving arm)",
    2: "too far: the elbow circle and the driven-arm sphere do not meet (distance > a + c cos th3)",
    3: "too close: the elbow circle and the driven-arm sphere do not meet (distance < |a - c cos th3|)",
    4: "the other assembly mode: the platform would be on the far side of the plane of the "
    "elbows (above it near home; the working mode's forward kinematics puts the tool elsewhere)",
    5: "the point is not finite (NaN or inf)",
}
#: Reason codes of forward results.
FORWARD_REASONS = {
    0: "reachable",
    1: "the three driven arms cannot meet (no common point of the spheres)",
    2: "degenerate: the three elbow centres are collinear or coincide (e.g. all arms vertical "
    "when r1 = r2)",
    3: "the angles are not finite (NaN or inf)",
    4: "near a parallel (type-II) singularity: the solution cannot be trusted to the forward "
    "tolerance (two or more driven arms nearly parallel)",
    5: f"a driving angle is beyond +-{THETA_LIMIT:.0f} rad (2**19 rad, 83,443 turns): a unit or "
    "data error, not an angle a drive can take",
}
_EPS = float(np.finfo(np.float64).eps)
_SQRT3 = float(np.sqrt(3.0))
_BRANCHES = {"outward": -1.0, "inward": 1.0}

# --------------------------------------------------------------------------- backends
# The selection lives in deltacomp.backends (a registry and a context variable); these names
# stay for callers of the earlier API.
NO_NUMBA_ENV = _backends.NO_NUMBA_ENV


def backend(name: str | None = None, *, threads: int | None = None):
    """``backend()``: the backend in effect, ``'numba'`` or ``'numpy'``; ``with
    backend("numpy"):`` selects one for a block. See :func:`deltacomp.backends.backend`."""
    return _backends.backend(name, threads=threads)


def set_backend(name: str | None) -> None:
    """Set the process default backend (outside any ``backend(...)`` block); ``None`` decides
    afresh. Prefer the scoped ``with deltacomp.backend(name):``.

    Raises
    ------
    ImportError
        ``'numba'`` was asked for and numba cannot be imported.
    """
    _backends.set_default(name)


def use_backend(name: str | None):
    """Context manager: ``name`` inside the block (``None``: the process default), the previous
    choice after; the same as ``backend(name)`` (kept for callers of the earlier API)."""
    return _backends.backend(name if name is not None else _backends._default_name())


def _batch_shape(arr: NDArray, table: NDArray, what: str) -> tuple[int, ...]:
    try:
        return np.broadcast_shapes(arr.shape[:-1], table.shape[:-2])
    except ValueError:
        raise ShapeError(
            f"{what} {arr.shape} and robot parameters {table.shape[:-1]} do not broadcast"
        ) from None


def as_batch3(x: ArrayLike, name: str) -> NDArray[np.float64]:
    """``x`` as a float64 array of shape ``(..., 3)``: the input conversion of every batched
    function. A :class:`ShapeError` quotes the shape; an :class:`ArrayTypeError` refuses complex,
    string, boolean and object arrays and masked arrays with masked values
    (:func:`deltacomp._chains.as_real_array`), naming ``name`` and the dtype."""
    arr = as_real_array(x, name)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ShapeError(f"{name}: expected shape (..., 3), got {arr.shape}")
    return arr


def _check_unreachable(unreachable: str) -> None:
    if unreachable not in ("raise", "nan", "mask"):
        raise ValueError(f"unreachable: expected 'raise', 'nan' or 'mask', got {unreachable!r}")


def _finish(res, arg, unreachable: str, attr: str):
    """``res.<attr>`` after raising for unreachable entries if ``unreachable == 'raise'``;
    ``(res.<attr>, res.reachable)`` for ``'mask'``."""
    if unreachable == "raise":
        res.raise_if_unreachable(arg)
    if unreachable == "mask":
        return getattr(res, attr), res.reachable
    return getattr(res, attr)


def _first_indices(mask: NDArray[np.bool_], limit: int) -> list[tuple[int, ...]]:
    idx = np.argwhere(mask)[:limit]
    return [tuple(int(v) for v in row) for row in idx]


def describe_chain_reasons(codes) -> str:
    """``'chains 1, 3: too far ...; chain 2: ...'`` for per-chain reason codes (zeros skipped)."""
    groups: dict[int, list[int]] = {}
    for k, code in enumerate(np.asarray(codes).tolist()):
        if code:
            groups.setdefault(int(code), []).append(k + 1)
    return "; ".join(
        f"chain{'s' if len(ks) > 1 else ''} {', '.join(map(str, ks))}: {REASONS[code]}"
        for code, ks in groups.items()
    )


# --------------------------------------------------------------------------- Table 1 chain
def trans(axis: str, dist: ArrayLike) -> NDArray[np.float64]:
    """Homogeneous translation ``M(axis, dist)``, shape ``dist.shape + (4, 4)``."""
    dist = np.asarray(dist, dtype=float)
    out = np.broadcast_to(np.eye(4), dist.shape + (4, 4)).copy()
    out[..., "xyz".index(axis), 3] = dist
    return out


def rot(axis: str, angle: ArrayLike) -> NDArray[np.float64]:
    """Homogeneous rotation ``R(axis, angle)`` (right-handed), shape ``angle.shape + (4, 4)``.

    ``R(y, alpha)`` is the paper's eq. (2).
    """
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    out = np.broadcast_to(np.eye(4), angle.shape + (4, 4)).copy()
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def dh_chain(
    theta1: ArrayLike,
    theta2: ArrayLike,
    theta3: ArrayLike,
    *,
    r1: float,
    r2: float,
    a: float,
    c: float,
    d: float,
    alpha: float,
    theta4: ArrayLike = 0.0,
    theta5: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """``O T_6`` of one chain: the product of the six transforms of Table 1 (eq. 3).

    Row 2 of Table 1 reads ``R(x, a) M(z, th1)``; a rotation by a length is meaningless and the
    result must match eq. (3), so the intended transform translates by ``a`` along x and then
    rotates by ``th1`` about z: ``1T2 = M(x, a) R(z, th1) R(z, -th2)``.

    Returns
    -------
    ndarray, (..., 4, 4)
        Pose of frame 6 (tool frame N) in the global frame, lengths in mm.
    """
    t1, t2, t3, t4, t5 = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (theta1, theta2, theta3, theta4, theta5))
    )
    T01 = rot("y", np.full(t1.shape, alpha)) @ trans("x", np.full(t1.shape, r1)) @ rot("z", -t1)
    T12 = trans("x", np.full(t1.shape, a)) @ rot("z", t1) @ rot("z", -t2)
    T23 = rot("y", t3)
    T34 = trans("x", np.full(t1.shape, c)) @ rot("y", -t3) @ rot("z", t2)
    T45 = trans("x", np.full(t1.shape, -r2)) @ rot("y", np.full(t1.shape, -alpha)) @ rot("y", t4)
    T56 = trans("y", np.full(t1.shape, -d)) @ rot("x", t5)
    return T01 @ T12 @ T23 @ T34 @ T45 @ T56


def chain_point_closed_form(
    theta1: ArrayLike,
    theta2: ArrayLike,
    theta3: ArrayLike,
    *,
    r1: ArrayLike,
    r2: ArrayLike,
    a: ArrayLike,
    c: ArrayLike,
    d: ArrayLike,
    alpha: ArrayLike,
) -> NDArray[np.float64]:
    """Tool point of one chain from its three joint angles, eq. (6). Shape ``(..., 3)`` mm."""
    t1, t2, t3 = (np.asarray(v, dtype=float) for v in (theta1, theta2, theta3))
    ca, sa = np.cos(alpha), np.sin(alpha)
    xl = r1 - np.asarray(r2) + a * np.cos(t1) + c * np.cos(t2) * np.cos(t3)
    zl = -c * np.sin(t3)
    y = -a * np.sin(t1) - c * np.sin(t2) * np.cos(t3) - d
    x = xl * ca + zl * sa
    z = -xl * sa + zl * ca
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


# --------------------------------------------------------------------------- inverse
@dataclass(frozen=True)
class InverseResult:
    """Result of :func:`solve_inverse`.

    Attributes
    ----------
    theta : ndarray, (..., 3), rad
        Commanded driving angles theta_i1 (actual arm angle minus the driving error); NaN where
        a chain is unreachable.
    theta2, theta3 : ndarray, (..., 3), rad
        Passive angles of the driven arms (rotation and swing, Table 1), NaN where unreachable.
    reachable : ndarray of bool, (...)
        True where all three chains have a solution.
    reason : ndarray of int, (..., 3)
        Per-chain reason code, see :data:`REASONS` (0 = reachable).
    """

    theta: NDArray[np.float64]
    theta2: NDArray[np.float64]
    theta3: NDArray[np.float64]
    reachable: NDArray[np.bool_]
    reason: NDArray[np.int8]

    def raise_if_unreachable(self, points: ArrayLike, *, limit: int = 5) -> None:
        """Raise :class:`UnreachableError` naming the first ``limit`` unreachable points."""
        if self.reachable.all():  # the common case, without counting (a pass over a bool array)
            return
        bad = ~self.reachable
        count = int(bad.sum())
        if not count:
            return
        pts = np.asarray(points, dtype=float)
        pts = np.broadcast_to(pts, self.theta.shape)
        idx = _first_indices(bad, limit)
        chains, reasons, parts = [], [], []
        for ix in idx:
            r = self.reason[ix]
            ch = [k + 1 for k in range(3) if r[k]]
            chains.append(ch)
            why = describe_chain_reasons(r)
            reasons.append(why)
            p = ", ".join(f"{v:.6g}" for v in pts[ix])
            parts.append(f"index {ix}: point ({p}) mm, {why}")
        total = int(np.prod(self.reachable.shape)) if self.reachable.shape else 1
        msg = f"{count} of {total} point(s) unreachable; first: " + " | ".join(parts)
        raise UnreachableError(msg, indices=idx, chains=chains, reasons=reasons, count=count)


def solve_inverse(
    points: ArrayLike, chains: ChainArrays, *, branch: str = "outward"
) -> InverseResult:
    """Closed-form inverse kinematics (section 4.2) with per-chain parameters; never raises
    for unreachable points (they get NaN and a reason code).

    Parameters
    ----------
    points : array_like, (..., 3), mm
        Desired tool positions (any real dtype, any memory layout).
    chains : ChainArrays
        Effective parameters (nominal or actual robot), broadcasting against ``(..., 3)``; leading
        dimensions index robots, e.g. ``(N, 1, 3)`` fields with ``(M, 3)`` points give
        ``(N, M, 3)`` results.
    branch : {'outward', 'inward'}
        Elbow branch; 'outward' is the paper's.

    Notes
    -----
    Runs the compiled kernels of :mod:`deltacomp._fast` when :func:`backend` is ``'numba'``,
    else :func:`_reference_solve_inverse`; the two agree to about 1e-15 rad.
    """
    return _solve_inverse(points, chains, None, branch)


def _solve_inverse(points, chains: ChainArrays, table, branch: str) -> InverseResult:
    """:func:`solve_inverse` with an optional precomputed :func:`param_table` of ``chains``."""
    p = as_batch3(points, "points")
    if branch not in _BRANCHES:
        raise ValueError(f"branch: expected one of {sorted(_BRANCHES)}, got {branch!r}")
    fast = _backends.kernels()
    if fast is None:
        return _reference_solve_inverse(p, chains, branch=branch)
    if table is None:
        table = param_table(chains)
    _batch_shape(p, table, "points")
    th, th2, th3, reason, reach = fast.solve_inverse(p, table, _BRANCHES[branch])
    return InverseResult(theta=th, theta2=th2, theta3=th3, reachable=reach, reason=reason)


def _reference_solve_inverse(
    points: ArrayLike, chains: ChainArrays, *, branch: str = "outward"
) -> InverseResult:
    """The plain NumPy implementation of :func:`solve_inverse` (the reference of the kernels)."""
    p = as_batch3(points, "points")
    if branch not in _BRANCHES:
        raise ValueError(f"branch: expected one of {sorted(_BRANCHES)}, got {branch!r}")
    sign = _BRANCHES[branch]
    x, y, z = p[..., 0:1], p[..., 1:2], p[..., 2:3]
    ca, sa = np.cos(chains.alpha), np.sin(chains.alpha)
    # silent: a huge or non-finite point overflows or gives NaN, which the reason codes name
    with np.errstate(all="ignore"):
        tx = x * ca - z * sa
        ty = y + chains.D
        tz = x * sa + z * ca
    a, c = chains.a, chains.c
    with np.errstate(all="ignore"):
        k0 = tx + (chains.r2 - chains.r1)
        s3 = -tz / c
        lateral_ok = np.abs(s3) <= 1.0
        th3 = np.arcsin(s3)
        # (c cos th3)^2 = c^2 - tz^2: the same q as the compiled kernel, bit for bit
        rr = np.sqrt(k0 * k0 + ty * ty)
        E = 0.5 * (k0 * k0 + a * a + ty * ty - (c * c - tz * tz))
        q = E / (a * rr)
        th_act = -np.arctan2(ty, k0) + sign * np.arccos(q)
        th_act = np.arctan2(np.sin(th_act), np.cos(th_act))  # wrap to (-pi, pi]
        th2 = np.arctan2(-ty - a * np.sin(th_act), k0 - a * np.cos(th_act))
    reason = np.zeros(q.shape, dtype=np.int8)
    reason[~lateral_ok] = 1
    reason[lateral_ok & ~(q <= 1.0) & ~(q < -1.0)] = 2  # q > 1 or NaN (rr == 0 is "too close")
    reason[lateral_ok & (q < -1.0)] = 3
    reason[lateral_ok & (rr == 0.0)] = 3
    reason[np.broadcast_to(~np.isfinite(p).all(axis=-1, keepdims=True), reason.shape)] = 5
    ok = reason == 0
    nan = np.nan
    theta = np.where(ok, th_act - chains.dtheta, nan)
    all_ok = ok.all(axis=-1)
    if all_ok.any():
        other = all_ok & _other_assembly_mode(
            np.where(all_ok[..., None], p, 0.0), np.where(all_ok[..., None], theta, 0.0), chains)
        reason[other] = 4
        ok = reason == 0
        theta = np.where(ok, theta, nan)
    return InverseResult(
        theta=theta,
        theta2=np.where(ok, th2, nan),
        theta3=np.where(ok, th3, nan),
        reachable=ok.all(axis=-1),
        reason=reason,
    )


def _home_sign(chains: ChainArrays) -> NDArray[np.float64]:
    """Orientation of the working assembly mode, ``(...)``: the sign of the y component of
    ``n = (S2 - S1) x (S3 - S1)`` at the home pose (all arm angles 0; +1 for alpha = 0, 120,
    240 deg). The working mode is the intersection of the three spheres on the ``-sig n`` side
    of the plane of the elbow centres: below the elbows at home, and by continuity the same mode
    wherever that plane turns (choosing "below" by the sign of n_y at each pose would switch
    modes where the plane is vertical). The formula of ``_fast._home_sign_p``."""
    xl = np.broadcast_to(chains.a - (chains.r2 - chains.r1), np.broadcast_shapes(
        np.shape(chains.a), np.shape(chains.r1), np.shape(chains.r2), np.shape(chains.alpha)))
    ca, sa = np.cos(chains.alpha), np.sin(chains.alpha)
    x, z = xl * ca, -xl * sa
    e2x, e2z = x[..., 1] - x[..., 0], z[..., 1] - z[..., 0]
    e3x, e3z = x[..., 2] - x[..., 0], z[..., 2] - z[..., 0]
    return np.where(e2z * e3x - e2x * e3z < 0.0, -1.0, 1.0)


def _other_assembly_mode(points, theta, chains: ChainArrays) -> NDArray[np.bool_]:
    """Whether the tool at ``points (..., 3)`` mm with the driving angles ``theta (..., 3)`` rad
    lies on the ``+sig n`` side of the plane of the three elbow centres (shifted by D, as the
    forward kinematics uses them) by more than ``1e-10 c_1``: the other assembly mode, which
    :func:`solve_forward` (the working mode, :func:`_home_sign`) does not return. The formula
    of ``_fast._other_mode``."""
    u = loop_vectors(points, theta, chains)
    e2 = u[..., 0, :] - u[..., 1, :]
    e3 = u[..., 0, :] - u[..., 2, :]
    n = np.cross(e2, e3)
    w = np.einsum("...k,...k->...", u[..., 0, :], n)
    tol = 1e-10 * np.broadcast_to(chains.c, u.shape[:-1])[..., 0]
    with np.errstate(invalid="ignore"):
        return (w * _home_sign(chains) > 0.0) & (w * w > (tol * tol) * np.einsum("...k,...k->...", n, n))


def inverse(
    points: ArrayLike,
    chains: ChainArrays,
    *,
    branch: str = "outward",
    unreachable: str = "raise",
) -> NDArray[np.float64]:
    """Commanded driving angles ``(..., 3)`` rad; see :func:`solve_inverse`.

    ``unreachable='raise'`` raises :class:`UnreachableError`; ``'nan'`` leaves NaN there;
    ``'mask'`` returns ``(theta, reachable)`` with NaN there and the boolean mask ``(...)``.
    """
    _check_unreachable(unreachable)
    fast = _backends.kernels()
    if fast is None:
        return _finish(solve_inverse(points, chains, branch=branch), points, unreachable, "theta")
    return _inverse_theta(fast, points, param_table(chains), branch, unreachable,
                          lambda p: solve_inverse(p, chains, branch=branch))


# --------------------------------------------------------------------------- forward
def elbow_centres(theta: ArrayLike, chains: ChainArrays) -> NDArray[np.float64]:
    """Centres of the driven-arm spheres in tool coordinates, shape ``(..., 3 chains, 3 xyz)``.

    Chain i's centre is its elbow B_i moved by ``-r2_i`` along the chain direction and by ``-D``
    along y, so that the tool point T satisfies ``|T - S_i| = c_i`` for every chain.
    """
    th = as_batch3(theta, "theta") + chains.dtheta
    a = chains.a
    with np.errstate(invalid="ignore"):  # inf angles: NaN centres, reason 3 of the forward
        xl = chains.r1 - chains.r2 + a * np.cos(th)
        yl = -a * np.sin(th) - chains.D
    ca, sa = np.cos(chains.alpha), np.sin(chains.alpha)
    return np.stack(np.broadcast_arrays(xl * ca, yl, -xl * sa), axis=-1)


@dataclass(frozen=True)
class ForwardResult:
    """Result of :func:`solve_forward`.

    Attributes
    ----------
    points : ndarray, (..., 3), mm
        Tool position (NaN where unreachable).
    reachable : ndarray of bool, (...)
    reason : ndarray of int, (...)
        See :data:`FORWARD_REASONS`.
    bound : ndarray, (...), mm
        First-order bound on the rounding error of ``points`` (from the loop-closure residuals
        and the pose's conditioning, see :func:`_reference_solve_forward`); also given where
        the pose is refused for it (reason 4), NaN for the other reasons.
    """

    points: NDArray[np.float64]
    reachable: NDArray[np.bool_]
    reason: NDArray[np.int8]
    bound: NDArray[np.float64]

    def raise_if_unreachable(self, theta: ArrayLike, *, limit: int = 5) -> None:
        """Raise :class:`UnreachableError` naming the first ``limit`` poses without a solution."""
        if self.reachable.all():
            return
        bad = ~self.reachable
        count = int(bad.sum())
        if not count:
            return
        th = np.broadcast_to(np.asarray(theta, dtype=float), self.points.shape)
        idx = _first_indices(bad, limit)
        parts, reasons = [], []
        for ix in idx:
            why = FORWARD_REASONS[int(self.reason[ix])]
            if int(self.reason[ix]) == 4:
                why += f" (error bound {float(self.bound[ix]):.3g} mm)"
            reasons.append(why)
            ang = ", ".join(f"{np.degrees(v):.6g}" for v in th[ix])
            parts.append(f"index {ix}: theta ({ang}) deg, {why}")
        total = int(np.prod(self.reachable.shape)) if self.reachable.shape else 1
        msg = f"{count} of {total} pose(s) have no forward solution; first: " + " | ".join(parts)
        raise UnreachableError(msg, indices=idx, chains=[[] for _ in idx], reasons=reasons, count=count)


def solve_forward(theta: ArrayLike, chains: ChainArrays) -> ForwardResult:
    """Exact forward kinematics: intersection of the three driven-arm spheres, closed form.

    Parameters
    ----------
    theta : array_like, (..., 3), rad
        Commanded driving angles (the driving error ``chains.dtheta`` is added).
    chains : ChainArrays
        Effective parameters of the robot, broadcasting as in :func:`solve_inverse`.

    Notes
    -----
    Compiled kernels when :func:`backend` is ``'numba'``, else :func:`_reference_solve_forward`.
    """
    return _solve_forward(theta, chains, None)


def _solve_forward(theta, chains: ChainArrays, table) -> ForwardResult:
    """:func:`solve_forward` with an optional precomputed :func:`param_table` of ``chains``."""
    th = as_batch3(theta, "theta")
    fast = _backends.kernels()
    if fast is None:
        return _reference_solve_forward(th, chains)
    if table is None:
        table = param_table(chains)
    _batch_shape(th, table, "theta")
    pts, reason, reach, bound = fast.solve_forward(th, table)
    return ForwardResult(points=pts, reachable=reach, reason=reason, bound=bound)


def _forward_scales(chains: ChainArrays, shape: tuple[int, ...]):
    """Per-robot constants of the forward's rounding analysis, each of batch shape ``shape``:
    ``delta`` (mm), the absolute rounding error allowed in a sphere centre or radius,
    ``FORWARD_ROUNDING * eps * L`` with ``L = max_i (a_i + |r2_i - r1_i| + |D_i| + c_i)`` (the
    size of every coordinate and length of the problem); ``cmin`` (mm), the shortest driven arm;
    ``tol`` (mm), the bound a returned solution must meet, :data:`FORWARD_RTOL` ``* c_1``.
    The formulas of ``_fast._fwd_scales``."""
    def per_chain(v):
        return np.broadcast_to(np.asarray(v, dtype=float), shape + (3,))
    a, c = per_chain(chains.a), per_chain(chains.c)
    L = (a + np.abs(per_chain(chains.r2) - per_chain(chains.r1)) + np.abs(per_chain(chains.D))
         + c).max(axis=-1)
    return FORWARD_ROUNDING * _EPS * L, c.min(axis=-1), FORWARD_RTOL * c[..., 0]


def _reference_solve_forward(theta: ArrayLike, chains: ChainArrays) -> ForwardResult:
    """The plain NumPy implementation of :func:`solve_forward` (the reference of the kernels).

    The closed form (radical plane of the three spheres, then the line through it) is checked
    against the loop closure: with ``u_i = T - S_i`` and the residuals ``rho_i = |u_i|^2 - c_i^2``
    the returned T solves the problem with arm lengths changed by ``eps_i = rho_i / (2 c_i)``,
    so to first order it is within ``|U^-1| (max eps_i + delta)`` of the exact solution, ``U``
    the matrix of unit arm directions (``|U^-1|_F <= sqrt(3) / |det U|``) and ``delta`` the
    rounding of the data (:func:`_forward_scales`). That is the ``bound``; a pose whose bound
    exceeds :data:`FORWARD_RTOL` ``* c_1`` is reason 4 (near a parallel singularity the closed
    form loses up to hundreds of mm while its residuals show it). Elbow centres are
    degenerate (reason 2) when they are collinear or coincide within ``delta``:
    ``|e2 x e3| <= 4 delta |(e2, e3)|``.
    """
    S = elbow_centres(theta, chains)
    batch = S.shape[:-2]
    c = np.broadcast_to(chains.c, S.shape[:-1])
    cs = c * c
    S1 = S[..., 0, :]
    e2 = S[..., 1, :] - S1
    e3 = S[..., 2, :] - S1
    g22 = np.einsum("...k,...k->...", e2, e2)
    g33 = np.einsum("...k,...k->...", e3, e3)
    g23 = np.einsum("...k,...k->...", e2, e3)
    c1s = cs[..., 0]
    b2 = 0.5 * (g22 + c1s - cs[..., 1])
    b3 = 0.5 * (g33 + c1s - cs[..., 2])
    n = np.cross(e2, e3)
    det = np.einsum("...k,...k->...", n, n)  # = g22 g33 - g23^2 (Lagrange)
    delta, cmin, tol = _forward_scales(chains, batch)
    # collinear or coincident within the rounding of the centres: |n| <= 4 delta |(e2, e3)|
    degenerate = ~(det > (16.0 * delta * delta) * (g22 + g33))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        u = (g33 * b2 - g23 * b3) / det
        v = (g22 * b3 - g23 * b2) / det
        h = u[..., None] * e2 + v[..., None] * e3
        hh = np.einsum("...k,...k->...", h, h)
        rem = c1s - hh
        miss = _miss(rem, hh, g22, g33, g23, b2, b3, det, c1s, delta)
        s = np.sqrt(np.maximum(rem, 0.0) / det)
        s = -_home_sign(chains) * s  # the working mode: the -sig n side of the elbows' plane
        P = S1 + h + s[..., None] * n
        bound = _closure_bound(P, S, cs, delta, cmin)
    reason = np.zeros(det.shape, dtype=np.int8)
    reason[~(bound <= tol)] = 4
    reason[miss | ~np.isfinite(rem)] = 1
    reason[degenerate] = 2
    if (reason == 4).any():  # the closed form lost accuracy the pose may allow: refine
        P, bound, reason = _refine(P, S, cs, delta, cmin, tol, _home_sign(chains), bound, reason)
    th = np.broadcast_to(np.asarray(theta, dtype=float), S.shape[:-1])
    reason[~(np.abs(th) < THETA_LIMIT).all(axis=-1)] = 5  # beyond the limit (and NaN, next)
    reason[~np.isfinite(th).all(axis=-1)] = 3
    ok = reason == 0
    return ForwardResult(points=np.where(ok[..., None], P, np.nan), reachable=ok, reason=reason,
                         bound=np.where(ok | (reason == 4), bound, np.nan))


def _miss(rem, hh, g22, g33, g23, b2, b3, det, c1s, delta):
    """Whether the spheres miss each other: the remainder ``rem = c1^2 - |h|^2`` is negative
    beyond its rounding. ``h`` has the rounding error ``dh`` of the Gram solve (cancellation in
    ``g33 b2 - g23 b3``, ``4 eps (|g33 b2| + |g23 b3|) |e2| / det`` and its twin) and of the
    centres (``2 delta |h| sqrt((g22 + g33) / det)``), so ``rem`` is known to ``1e-12 c1^2 +
    2 |h| dh``; compared squared, as in ``_fast._spheres``. Near-parallel centre differences
    (two arms vertical when r1 = r2) make that large: the foot point is then refused by the
    bound (reason 4) instead of being called a miss."""
    ea = np.abs(g33 * b2) + np.abs(g23 * b3)
    eb = np.abs(g22 * b3) + np.abs(g23 * b2)
    dh2 = ((16.0 * _EPS * _EPS) * (ea * ea * g22 + eb * eb * g33) / det
           + (4.0 * delta * delta) * hh * (g22 + g33)) / det
    excess = -rem - 1e-12 * c1s
    return (excess > 0.0) & (excess * excess > 8.0 * hh * dh2)


def _refine(P, S, cs, delta, cmin, tol, sig, bound, reason):
    """Two Newton steps on the loop closure ``|T - S_i|^2 = c_i^2`` for the poses of reason 4,
    then their bound from the refined point's own residuals; accepted (reason 0) if it meets
    ``tol`` and stays on the working side (``det(u)`` of the sign ``-sig``). Near a parallel
    singularity the closed form (radical plane, then the line through it) can lose far more
    than the pose's conditioning allows (seed 7155 of the round-trip test: |det| 1.8e-3, bound
    6.7e-6 mm before, 1e-12 mm after). The formulas of ``_fast._refine``."""
    idx = reason == 4  # a boolean mask: also for one pose (0-d reason), where nonzero() refuses
    T = P[idx]
    Sk, csk = S[idx], cs[idx]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(2):
            u = T[..., None, :] - Sk
            f = 0.5 * (np.einsum("...ik,...ik->...i", u, u) - csk)
            C = np.stack([np.cross(u[..., 1, :], u[..., 2, :]), np.cross(u[..., 2, :], u[..., 0, :]),
                          np.cross(u[..., 0, :], u[..., 1, :])], axis=-1)  # U^-1 = C / det U
            dU = np.einsum("...k,...k->...", u[..., 0, :], C[..., :, 0])
            T = T - np.einsum("...ij,...j->...i", C, f) / dU[..., None]
        b = _closure_bound(T, Sk, csk, np.broadcast_to(delta, reason.shape)[idx],
                           np.broadcast_to(cmin, reason.shape)[idx])
        u = T[..., None, :] - Sk
        side = np.einsum("...k,...k->...", u[..., 0, :], np.cross(u[..., 1, :], u[..., 2, :]))
        good = (b <= np.broadcast_to(tol, reason.shape)[idx]) & (side * np.broadcast_to(sig, reason.shape)[idx] < 0)
    # arrays (one pose gives 0-d values, which NumPy may hand back as scalars)
    P, bound, reason = np.array(P, dtype=float), np.array(bound, dtype=float), np.array(reason)
    P[idx] = np.where(good[..., None], T, P[idx])
    bound[idx] = np.where(good, b, bound[idx])
    reason[idx] = np.where(good, 0, 4)
    return P, bound, reason


def _closure_bound(P, S, cs, delta, cmin):
    """First-order bound (mm) on the distance of ``P (..., 3)`` from the exact solution of the
    spheres ``S (..., 3, 3)``, ``cs = c^2 (..., 3)``: ``sqrt(3) c1 c2 c3 / |det(u)| *
    (max_i |rho_i| / (2 cmin) + delta)``, ``u_i = P - S_i``, ``rho_i = |u_i|^2 - c_i^2``
    (see :func:`_reference_solve_forward`). The formula of ``_fast._closure_bound``."""
    uu = P[..., None, :] - S
    rho = np.einsum("...ik,...ik->...i", uu, uu) - cs
    triple = np.einsum("...k,...k->...", uu[..., 0, :], np.cross(uu[..., 1, :], uu[..., 2, :]))
    err = np.abs(rho).max(axis=-1) / (2.0 * cmin) + delta
    return _SQRT3 * np.sqrt(cs[..., 0] * cs[..., 1] * cs[..., 2]) * err / np.abs(triple)


def forward(theta: ArrayLike, chains: ChainArrays, *, unreachable: str = "raise") -> NDArray[np.float64]:
    """Tool position ``(..., 3)`` mm; see :func:`solve_forward`."""
    _check_unreachable(unreachable)
    return _finish(solve_forward(theta, chains), theta, unreachable, "points")


# --------------------------------------------------------------------------- one robot
def _as_xyz(v) -> tuple[float, float, float] | None:
    """Three Python floats if ``v`` is a plain length-3 vector (the single-point fast path)."""
    t = type(v)
    if t is np.ndarray:
        if v.shape != (3,) or v.dtype.itemsize > 8:  # (a long double: the general path)
            return None
        if v.dtype.kind == "f":
            return v.tolist()  # type: ignore[return-value]  (indexed like the tuple)
        if v.dtype.kind in "iu":  # as floats: a uint64 above 2**63 is no int64 for the kernel
            return [float(c) for c in v.tolist()]  # type: ignore[return-value]
        return None
    if (t is list or t is tuple) and len(v) == 3:
        x, y, z = v
        if type(x) in _SCALARS and type(y) in _SCALARS and type(z) in _SCALARS:
            return float(x), float(y), float(z)
    return None


_SCALARS = (float, int, np.float64, np.float32, np.int64, np.int32)


#: the one dtype the entry point takes (compared by identity: a byte-swapped float64 is another
#: object and goes the general way)
F64 = np.dtype(np.float64)


def robot_inverse(robot, points: ArrayLike, branch: str, unreachable: str) -> NDArray[np.float64]:
    """:meth:`DeltaRobot.inverse <deltacomp.geometry.DeltaRobot.inverse>`: a single point of
    shape (3,) goes straight to a compiled scalar kernel (about 1 us), anything else to
    :func:`inverse`; both give the same bits."""
    fast = _backends.kernels()
    key = _backends._scoped.get()
    if fast is not None and key not in _backends.POINT_INVERSE and hasattr(
            fast, "inverse_point_entry"):
        # the compiled entry point of the one-point inverse of a float64 (3,) array, for the
        # next calls of DeltaRobot.inverse under the same backend selection
        _backends.POINT_INVERSE[key] = fast.inverse_point_entry()
    if fast is not None and branch in _BRANCHES and unreachable in ("raise", "nan"):
        xyz = _as_xyz(points)
        if xyz is not None:
            out = np.empty(3)
            packed = fast.inverse_point(xyz[0], xyz[1], xyz[2], robot._kernel_table,
                                        _BRANCHES[branch], out)
            if not packed or unreachable == "nan":
                return out
    _check_unreachable(unreachable)
    if fast is None:
        return _finish(robot_solve_inverse(robot, points, branch), points, unreachable, "theta")
    return _inverse_theta(fast, points, robot._kernel_table.reshape(3, NPAR), branch, unreachable,
                          lambda p: robot_solve_inverse(robot, p, branch))


def _inverse_theta(fast, points, table, branch: str, unreachable: str, full):
    """The commanded angles of the kernels without the passive angles (``passive=False``); on
    an unreachable point with ``unreachable='raise'``, ``full(p)`` (the whole inverse result)
    names it."""
    p = as_batch3(points, "points")
    if branch not in _BRANCHES:
        raise ValueError(f"branch: expected one of {sorted(_BRANCHES)}, got {branch!r}")
    _batch_shape(p, table, "points")
    th, _, _, _reason, reach = fast.solve_inverse(p, table, _BRANCHES[branch], False)
    if unreachable == "mask":
        return th, reach
    if unreachable == "raise" and not reach.all():
        full(p).raise_if_unreachable(p)
    return th


def robot_solve_inverse(robot, points: ArrayLike, branch: str = "outward") -> InverseResult:
    """:meth:`DeltaRobot.solve_inverse <deltacomp.geometry.DeltaRobot.solve_inverse>` (with the
    robot's cached parameter table)."""
    table = robot._kernel_table.reshape(3, NPAR) if _backends.kernels() is not None else None
    return _solve_inverse(points, robot.chains(), table, branch)


def robot_solve_forward(robot, theta: ArrayLike) -> ForwardResult:
    """:meth:`DeltaRobot.solve_forward <deltacomp.geometry.DeltaRobot.solve_forward>`."""
    table = robot._kernel_table.reshape(3, NPAR) if _backends.kernels() is not None else None
    return _solve_forward(theta, robot.chains(), table)


def robot_forward(robot, theta: ArrayLike, unreachable: str) -> NDArray[np.float64]:
    """:meth:`DeltaRobot.forward <deltacomp.geometry.DeltaRobot.forward>`, with the same
    single-point fast path as :func:`robot_inverse`."""
    fast = _backends.kernels()
    if fast is not None and unreachable in ("raise", "nan"):
        t = _as_xyz(theta)
        if t is not None:
            out = np.empty(3)
            code = fast.forward_point(t[0], t[1], t[2], robot._kernel_table, out)
            if not code or unreachable == "nan":
                return out
    _check_unreachable(unreachable)
    if fast is None:
        return _finish(robot_solve_forward(robot, theta), theta, unreachable, "points")
    # the kernel without the error-bound output (only the message of a refused pose uses it)
    th = as_batch3(theta, "theta")
    table = robot._kernel_table.reshape(3, NPAR)
    _batch_shape(th, table, "theta")
    pts, _reason, reach, _ = fast.solve_forward(th, table, False)
    if unreachable == "mask":
        return pts, reach
    if unreachable == "raise" and not reach.all():
        robot_solve_forward(robot, th).raise_if_unreachable(th)
    return pts


# --------------------------------------------------------------------------- loop Jacobian
def loop_vectors(points: ArrayLike, theta: ArrayLike, chains: ChainArrays) -> NDArray[np.float64]:
    """``u_i = T - S_i``: vector along each driven arm, shape ``(..., 3 chains, 3 xyz)`` mm."""
    T = as_batch3(points, "points")
    return T[..., None, :] - elbow_centres(theta, chains)


def elbow_tangents(theta: ArrayLike, chains: ChainArrays) -> NDArray[np.float64]:
    """``dS_i / dtheta_i``, shape ``(..., 3 chains, 3 xyz)`` mm/rad."""
    th = as_batch3(theta, "theta") + chains.dtheta
    a = chains.a
    ca, sa = np.cos(chains.alpha), np.sin(chains.alpha)
    dxl = -a * np.sin(th)
    dyl = -a * np.cos(th)
    return np.stack(np.broadcast_arrays(dxl * ca, dyl, -dxl * sa), axis=-1)


def loop_jacobian(
    points: ArrayLike, theta: ArrayLike, chains: ChainArrays
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Jacobians of the loop constraints ``f_i = |T - S_i|^2 - c_i^2 = 0``.

    Returns
    -------
    J_P : ndarray, (..., 3, 3)
        ``df_i / dT`` (rows ``2 u_i``), mm.
    J_theta : ndarray, (..., 3)
        Diagonal ``df_i / dtheta_i = -2 u_i . dS_i/dtheta_i``, mm^2/rad.
    """
    u = loop_vectors(points, theta, chains)
    t = elbow_tangents(theta, chains)
    return 2.0 * u, -2.0 * np.einsum("...ik,...ik->...i", u, t)


@dataclass(frozen=True)
class Conditioning:
    """Conditioning of the pose (see :func:`conditioning`).

    Attributes
    ----------
    cond : ndarray, (...)
        Condition number of ``dT/dtheta`` (1 is isotropic, inf is singular).
    sigma_min, sigma_max : ndarray, (...), mm/rad
        Extreme singular values of ``dT/dtheta``.
    parallel : ndarray, (...)
        ``|det|`` of the three unit driven-arm directions, in [0, 1]; 0 is a parallel (forward)
        singularity where the platform gains a freedom.
    serial : ndarray, (...)
        Smallest ``|cos|`` between a driven arm and its elbow's path, in [0, 1]; 0 is a serial
        (inverse) singularity at the workspace boundary, arm and driven arm aligned.
    """

    cond: NDArray[np.float64]
    sigma_min: NDArray[np.float64]
    sigma_max: NDArray[np.float64]
    parallel: NDArray[np.float64]
    serial: NDArray[np.float64]


def _robot_first(name: str, first, points, theta, array_level):
    """The robot-first form ``name(robot, points, theta=None)`` (theta: the robot's own inverse
    of points, NaN where unreachable), or the deprecated ``name(points, theta, chains)``."""
    if hasattr(first, "chains") and callable(first.chains):
        p = as_batch3(points, "points")
        th = first.inverse(p, unreachable="nan") if theta is None else theta
        return array_level(p, th, first.chains())
    import warnings

    warnings.warn(f"{name}(points, theta, chains) is deprecated: use {name}(robot, points[, theta]) "
                  f"or kinematics.pose_{name}(points, theta, chains)", DeprecationWarning, stacklevel=3)
    return array_level(first, points, theta)


def conditioning(robot, points: ArrayLike, theta: ArrayLike | None = None) -> Conditioning:
    """Conditioning of ``robot`` at ``points (..., 3)`` mm with the driving angles ``theta``
    (default: its own inverse of the points; NaN where unreachable). See
    :func:`pose_conditioning`, which takes the chain arrays instead of a robot. The earlier form
    ``conditioning(points, theta, chains)`` still works, with a DeprecationWarning."""
    return _robot_first("conditioning", robot, points, theta, pose_conditioning)


def amplification(robot, points: ArrayLike, theta: ArrayLike | None = None) -> "Amplification":
    """Error amplification (:class:`Amplification`, mm/mm and mm/rad) of ``robot`` at ``points``
    with the driving angles ``theta`` (default: its own inverse). See
    :func:`pose_amplification`; the earlier form ``amplification(points, theta, chains)`` still
    works, with a DeprecationWarning."""
    return _robot_first("amplification", robot, points, theta, pose_amplification)


def conditioning_from_loops(u: NDArray[np.float64], t: NDArray[np.float64]) -> Conditioning:
    """:class:`~deltacomp.kinematics.Conditioning` of poses of any family from its loop vectors
    ``u (..., 3, 3)`` (loops ``|u_i|^2 = const``, ``u_i`` the tool side minus the chain's joint
    ``S_i``) and driving tangents ``t = dS_i/ds_i (..., 3, 3)`` (``family.driving_tangents``).

    The same quantities as :func:`deltacomp.kinematics.pose_conditioning` (which is the rotary
    Delta's, with its elbow tangents): ``cond`` and the singular values of ``dT/ds`` (mm per
    the driving unit: mm/rad for arms, mm/mm for carriages), ``parallel = |det|`` of the unit
    loop directions, ``serial`` the smallest ``|cos|`` between a loop and its joint's path.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        un = u / np.linalg.norm(u, axis=-1, keepdims=True)
        tn = t / np.linalg.norm(t, axis=-1, keepdims=True)
    parallel = np.abs(np.linalg.det(un))
    serial = np.min(np.abs(np.einsum("...ik,...ik->...i", un, tn)), axis=-1)
    JP, Jt = 2.0 * u, -2.0 * np.einsum("...ik,...ik->...i", u, t)
    # dT/ds = -J_P^-1 diag(J_s) = -M^-1 with M = diag(J_s)^-1 J_P (see pose_conditioning)
    safe = np.abs(Jt) > 1e-12 * np.max(np.abs(JP), axis=-1) ** 2
    M = JP / np.where(safe, Jt, 1.0)[..., None]
    M = np.where(np.isfinite(M), M, 0.0)
    sv = np.linalg.svd(M, compute_uv=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        smax = np.where(safe.all(-1), 1.0 / sv[..., -1], np.inf)
        smin = np.where(safe.all(-1), 1.0 / sv[..., 0], 0.0)
        cond = np.where(safe.all(-1) & (sv[..., -1] > 0), sv[..., 0] / sv[..., -1], np.inf)
    return Conditioning(cond=cond, sigma_min=smin, sigma_max=smax, parallel=parallel, serial=serial)


def pose_conditioning(points: ArrayLike, theta: ArrayLike, chains: ChainArrays) -> Conditioning:
    """Conditioning of the poses ``(points, theta)`` of the robot(s) ``chains`` (points must
    match theta)."""
    # the rotary Delta's loops and elbow tangents; loop_jacobian is 2 u and -2 u . t, so the
    # family-generic form gives the same bits (and computes the loop vectors once, not twice)
    return conditioning_from_loops(loop_vectors(points, theta, chains), elbow_tangents(theta, chains))


#: Default of ``--max-amplification`` (mm of tool per mm of driven-arm error): poses above it
#: are "near singular". Over the README's workspace grid of the paper's robot (y -560 to -400,
#: x, z +-400 mm, 5 mm; 335,449 reachable points) the median is 3.3; 95.7 % lie below 15, and
#: 94.3 % on both the nominal pose and the pose of ``paper-table2``;
#: every exact error of ``paper-table2`` above 10x the grid's median (5.3 mm) is at a pose
#: above 15 (the largest below it: 36.2 mm). ``benchmarks/singular.py``, ``tests/test_singular.py``.
DEFAULT_MAX_AMPLIFICATION = 15.0


@dataclass(frozen=True)
class Amplification:
    """How much the pose amplifies errors (see :func:`amplification`).

    Attributes
    ----------
    length : ndarray, (...), mm/mm
        Largest tool displacement per mm of error along the driven arms, ``sigma_max(U^-1)``
        with ``U`` the unit arm directions. Every length error (arm lengths, platform radii,
        joint clearances as equivalent lengths) acts through it with a weight of at most 1;
        inf at a parallel (type-II) singularity. 1 is the best possible (orthogonal arms).
    joint : ndarray, (...), mm/rad
        Largest tool displacement per rad of driving-joint error, ``sigma_max(dT/dtheta)``
        (at most ``a`` times ``length``).
    """

    length: NDArray[np.float64]
    joint: NDArray[np.float64]

    def near_singular(self, max_amplification: float = DEFAULT_MAX_AMPLIFICATION) -> NDArray[np.bool_]:
        """``length > max_amplification`` (NaN, at unreachable poses, is not near singular)."""
        if not (max_amplification >= 1.0):
            raise ValueError(f"max_amplification: expected a number >= 1 (mm/mm), got {max_amplification!r}")
        return self.length > max_amplification


def pose_amplification(points: ArrayLike, theta: ArrayLike, chains: ChainArrays) -> Amplification:
    """Error amplification of the poses ``(points (..., 3) mm, theta (..., 3) rad)``: the closed
    loop's ``dT = U^-1 (length errors along the arms)`` and ``dT/dtheta``.

    ``theta`` must be the driving angles of ``points`` on ``chains`` (e.g. ``inverse(points)``);
    NaN rows give NaN. Cost: two batched 3 x 3 SVDs.
    """
    return amplification_from_loops(loop_vectors(points, theta, chains), elbow_tangents(theta, chains))


def amplification_from_loops(u: NDArray[np.float64], t: NDArray[np.float64]) -> Amplification:
    """:class:`Amplification` from the loop vectors ``u (..., 3, 3)`` (loops ``|u_i|^2 =
    const``) and the driving tangents ``t = dS_i/dtheta_i (..., 3, 3)`` of any family."""
    with np.errstate(invalid="ignore", divide="ignore"):
        un = u / np.linalg.norm(u, axis=-1, keepdims=True)
        # U^-1 = C / det U, C's columns the cross products of the rows of U: finite even at a
        # singular pose, so no inverse is formed and det U = 0 gives inf
        C = np.stack([np.cross(un[..., 1, :], un[..., 2, :]), np.cross(un[..., 2, :], un[..., 0, :]),
                      np.cross(un[..., 0, :], un[..., 1, :])], axis=-1)
        det = np.abs(np.einsum("...k,...k->...", un[..., 0, :], C[..., :, 0]))
        finite = np.isfinite(C).all(axis=(-2, -1)) & np.isfinite(det)
        C = np.where(finite[..., None, None], C, 0.0)
        # dT/dtheta = -U^-1 diag(w), w_i = -u_i . t_i / |u_i| (the loop f_i = |T - S_i|^2 - c_i^2)
        w = np.where(finite[..., None], np.einsum("...ik,...ik->...i", un, t), 0.0)
        s_len = np.linalg.svd(C, compute_uv=False)[..., 0]
        s_joint = np.linalg.svd(C * w[..., None, :], compute_uv=False)[..., 0]
        length = np.where(finite, s_len / det, np.nan)
        joint = np.where(finite, s_joint / det, np.nan)
    return Amplification(length=length, joint=joint)
