"""Independent reference computations for the compensation and paper-example tests.

Written from the paper and the robot description, not from deltacomp's kernels: a numerical
forward kinematics (scipy root finding on the three driven-arm lengths), the paper's own inverse
formula of section 4.2 (the quadratic in tan(theta/2)), the paper's eq. (7)-(13) y error at a
point on the axis, and the section 5 trajectory and fitted curves written out.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.optimize import fsolve as _fsolve


def fsolve(*args, **kw):
    """scipy's fsolve without its "not making good progress" warning at rounding level (the
    callers check the residual themselves)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return _fsolve(*args, **kw)


def chain_params(robot):
    """Effective (r1, r2, a, c, alpha, dtheta) per chain and the tool offset D."""
    e = robot.errors
    r1 = robot.r1 + np.array(e.dr1)
    r2 = robot.r2 + np.array(e.dr2)
    a = robot.a + np.array(e.da) + np.array(e.Re)
    c = robot.c + np.array(e.dc) + np.array(e.rho)
    alpha = np.array(robot.alpha) + np.array(e.dalpha)
    return r1, r2, a, c, alpha, np.array(e.dtheta), robot.d + e.dd


def forward_numeric(robot, theta, guess=(0.0, -500.0, 0.0)):
    """Tool position for commanded angles ``theta`` (3,) rad: base joint A_i at radius r1 in the
    direction (cos alpha, 0, -sin alpha), the arm turned down by theta + dtheta in the vertical
    plane through it, elbow B_i; the platform joint C_i = T + (0, D, 0) + r2 (cos alpha, 0,
    -sin alpha) is at distance c from B_i. Solved for T by root finding."""
    r1, r2, a, c, alpha, dth, D = chain_params(robot)
    u = np.stack([np.cos(alpha), np.zeros(3), -np.sin(alpha)], axis=-1)
    phi = np.asarray(theta, float) + dth
    B = (r1 + a * np.cos(phi))[:, None] * u + np.stack([np.zeros(3), -a * np.sin(phi), np.zeros(3)], -1)

    def f(T):
        C = T + np.array([0.0, D, 0.0]) + r2[:, None] * u
        return np.linalg.norm(C - B, axis=-1) - c

    T = fsolve(f, np.asarray(guess, float), xtol=1e-13)
    assert np.abs(f(T)).max() < 1e-9, f"no forward solution found for theta {theta}"
    return T


def command_numeric(robot, point):
    """Commanded angles that put the tool of ``robot`` at ``point`` (root finding on
    :func:`forward_numeric`), starting from 40 deg."""
    point = np.asarray(point, float)
    g = lambda th: forward_numeric(robot, th, point) - point  # noqa: E731
    th = fsolve(g, np.radians([40.0, 40.0, 40.0]), xtol=1e-13)
    assert np.abs(g(th)).max() < 1e-9, f"no command found for {point}"
    return th


def paper_inverse(point, r1=200.0, r2=200.0, a=200.0, c=400.0, d=0.0,
                  alpha_deg=(0.0, 120.0, 240.0)):
    """Section 4.2's formula for the nominal robot: theta_i1 = 2 atan((-t1 + sqrt(t1^2 -
    4 t2 t0)) / (2 t2)), with the root of the paper's 40.5 deg at (0, -500, 0)."""
    x, y, z = point
    out = []
    for al in np.radians(alpha_deg):
        tx = x * np.cos(al) - z * np.sin(al)
        ty = d + y
        tz = x * np.sin(al) + z * np.cos(al)
        th3 = np.arcsin(-tz / c)
        b0 = c * np.cos(th3)
        k0 = tx - r1 + r2
        t2 = b0**2 - k0**2 - a**2 - ty**2 - 2 * a * k0
        t1 = -4 * a * ty
        t0 = b0**2 - k0**2 - a**2 - ty**2 + 2 * a * k0
        out.append(2 * np.arctan((-t1 + np.sqrt(t1**2 - 4 * t2 * t0)) / (2 * t2)))
    return np.array(out)


def paper_dy_on_axis(y, err=0.02, a=200.0, c=400.0):
    """Eqs. (7), (9), (10), (12) summed (eq. 13), y direction, at (0, y, 0) with every error
    equal to ``err`` (Table 2) and dd = 0: theta_i3 = 0 there and sin(theta_i2) follows from
    eq. (6), y = -a sin(theta_i1) - c sin(theta_i2) cos(theta_i3)."""
    th1 = paper_inverse((0.0, y, 0.0))[0]
    s2 = (-y - a * np.sin(th1)) / c
    per_chain = np.sin(th1) * err + s2 * err + np.sin(th1) * err + a * np.cos(th1) * err + s2 * err
    return -3 * per_chain


def paper_trajectory(t):
    w = 2 * np.pi / 3
    return np.stack([30 * np.sin(w * t), -500 - 20 * t, 30 - 30 * np.cos(w * t)], axis=-1)


def paper_fit(t):
    """The paper's fitted curves of section 5, as printed."""
    dx = -2.22 * (t - 0.25) * (t - 2.75)
    dy = t - 9.35
    dz = -1.5 * np.sin(2 * np.pi / 3 * t + np.pi / 18) + 0.1 * t**2 + 0.03
    return np.stack([dx, dy, dz], axis=-1)
