"""Error models: paper (eqs. 7-13), linear (closed loop), exact."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given

import deltacomp as dc
from deltacomp.error_models import parameter_jacobian, transfer_coefficients
from conftest import random_errors, random_workspace_points, seeds


def paper_terms_by_hand(robot: dc.DeltaRobot, p: np.ndarray) -> np.ndarray:
    """Eqs. (7), (9), (10), (12) and (13), written out term by term for one point, in loops,
    with the passive angles recomputed from eq. (4)-(6) rather than taken from the library."""
    e = robot.errors
    r1, r2, a, c = robot.r1, robot.r2, robot.a, robot.c
    x, y, z = p
    dx = dy = dz = 0.0
    for i in range(3):
        al = robot.alpha[i]
        tx, ty, tz = x * np.cos(al) - z * np.sin(al), y + robot.d, x * np.sin(al) + z * np.cos(al)
        th3 = np.arcsin(-tz / c)
        k0, b0 = tx - r1 + r2, c * np.cos(th3)
        t2 = b0**2 - k0**2 - a**2 - ty**2 - 2 * a * k0
        t1 = -4 * a * ty
        t0 = b0**2 - k0**2 - a**2 - ty**2 + 2 * a * k0
        th1 = 2 * np.arctan((-t1 + np.sqrt(t1**2 - 4 * t2 * t0)) / (2 * t2))
        th2 = np.arctan2(-ty - a * np.sin(th1), k0 - a * np.cos(th1))
        ca, sa = np.cos(al), np.sin(al)
        c1, s1, c2, s2, c3, s3 = np.cos(th1), np.sin(th1), np.cos(th2), np.sin(th2), np.cos(th3), np.sin(th3)
        # eq. (7)
        dx += (ca * e.dr1[i] - ca * e.dr2[i] + c1 * ca * e.da[i]
               + (c2 * c3 * ca - s3 * sa) * e.dc[i]
               + (-r1 * sa + r2 * sa - a * c1 * sa - c * c2 * c3 * sa - c * s3 * ca) * e.dalpha[i])
        dy += -(s1 * e.da[i] + s2 * c3 * e.dc[i])
        dz += (-sa * e.dr1[i] + sa * e.dr2[i] - c1 * sa * e.da[i]
               - (c2 * c3 * sa + s3 * ca) * e.dc[i]
               + (-r1 * ca + r2 * ca - a * c1 * ca - c * c2 * c3 * ca + c * s3 * sa) * e.dalpha[i])
        # eq. (9)
        dx += c1 * ca * e.Re[i]
        dy += -s1 * e.Re[i]
        dz += -c1 * sa * e.Re[i]
        # eq. (10)
        dx += -a * s1 * ca * e.dtheta[i]
        dy += -a * c1 * e.dtheta[i]
        dz += a * s1 * sa * e.dtheta[i]
        # eq. (12)
        dx += (c2 * c3 * ca - s3 * sa) * e.rho[i]
        dy += -s2 * c3 * e.rho[i]
        dz += -(c2 * c3 * sa + s3 * ca) * e.rho[i]
    dy -= e.dd  # eq. (7), -delta d
    return np.array([dx, dy, dz])


def test_paper_model_t0_dy(table2):
    dP = dc.position_error(table2, [0.0, -500.0, 0.0], "paper")
    assert dP[1] == pytest.approx(-9.31, abs=0.005)
    assert abs(dP[0]) < 1e-12 and abs(dP[2]) < 1e-12


def test_paper_model_term_by_term(trajectory):
    rng = np.random.default_rng(7)
    robots = [dc.DeltaRobot.paper_table2(), dc.DeltaRobot.paper().with_errors(random_errors(rng))]
    for robot in robots:
        ours = dc.position_error(robot, trajectory, "paper")
        hand = np.array([paper_terms_by_hand(robot, p) for p in trajectory])
        assert np.allclose(ours, hand, atol=1e-10)


def test_paper_model_follows_paper_fits(table2):
    """Section 5's fitted curves, within their own looseness (0.6 mm; the x fit's ends are off)."""
    t = dc.paper_times()
    dP = dc.position_error(table2, dc.paper_trajectory(t), "paper")
    fx = -2.22 * (t - 0.25) * (t - 2.75)
    fy = t - 9.35
    fz = -1.5 * np.sin(2 * np.pi / 3 * t + np.pi / 18) + 0.1 * t**2 + 0.03
    inner = (t >= 0.3) & (t <= 2.7)
    assert np.max(np.abs(dP[inner, 0] - fx[inner])) < 0.65
    assert np.max(np.abs(dP[:, 1] - fy)) < 0.15
    assert np.max(np.abs(dP[:, 2] - fz)) < 0.7


@given(seeds)
def test_linear_matches_central_differences_of_exact(seed):
    rng = np.random.default_rng(seed)
    pts = random_workspace_points(rng, 5)
    K = transfer_coefficients(dc.DeltaRobot.paper(), pts, "linear")
    h = 1e-5
    for k in rng.choice(25, 6, replace=False):
        v = np.zeros(25)
        v[k] = h
        plus = dc.DeltaRobot.paper().with_errors(dc.ErrorParams.from_vector(v))
        minus = dc.DeltaRobot.paper().with_errors(dc.ErrorParams.from_vector(-v))
        fd = (dc.position_error(plus, pts, "exact") - dc.position_error(minus, pts, "exact")) / (2 * h)
        scale = np.max(np.abs(K[..., k])) + 1e-3
        assert np.max(np.abs(fd - K[..., k])) < 1e-6 * scale + 1e-7


def test_parameter_jacobian_at_actual_robot_vs_fd():
    """dT/de at a perturbed robot (what calibration needs), against central differences."""
    rng = np.random.default_rng(8)
    e0 = random_errors(rng).as_vector()
    robot = dc.DeltaRobot.paper().with_errors(dc.ErrorParams.from_vector(e0))
    theta = robot.nominal().inverse(random_workspace_points(rng, 4))
    T = robot.forward(theta)
    J = parameter_jacobian(T, theta, robot.chains())
    h = 1e-6
    for k in range(25):
        v = np.zeros(25)
        v[k] = h
        fp = robot.with_errors(dc.ErrorParams.from_vector(e0 + v)).forward(theta)
        fm = robot.with_errors(dc.ErrorParams.from_vector(e0 - v)).forward(theta)
        assert np.allclose((fp - fm) / (2 * h), J[..., k], rtol=1e-5, atol=1e-6)


def test_exact_and_linear_gap_shrinks_quadratically(trajectory):
    rng = np.random.default_rng(9)
    e = random_errors(rng)
    gaps = []
    for s in (1.0, 0.5, 0.25):
        robot = dc.DeltaRobot.paper().with_errors(e.scaled(s))
        gaps.append(np.max(np.abs(dc.position_error(robot, trajectory, "exact")
                                  - dc.position_error(robot, trajectory, "linear"))))
    assert 3.0 < gaps[0] / gaps[1] < 5.0 and 3.0 < gaps[1] / gaps[2] < 5.0


def test_dd_moves_tool_straight_down():
    robot = dc.DeltaRobot.paper().with_errors(dd=0.3)
    for model in dc.MODELS:
        assert np.allclose(dc.position_error(robot, [10.0, -520.0, 5.0], model), [0, -0.3, 0], atol=1e-9)


def test_unknown_model_lists_valid(table2):
    with pytest.raises(dc.DeltaCompError, match="paper, linear, exact"):
        dc.position_error(table2, [0, -500, 0], "exct")
    with pytest.raises(dc.DeltaCompError, match="paper, linear"):
        transfer_coefficients(table2, [0, -500, 0], "exact")


def test_unreachable_points_in_error_models(table2):
    pts = [[0, -500, 0], [0, -2000, 0]]
    for m in dc.MODELS:
        with pytest.raises(dc.UnreachableError):
            dc.position_error(table2, pts, m)
        out = dc.position_error(table2, pts, m, unreachable="nan")
        assert np.all(np.isfinite(out[0])) and np.all(np.isnan(out[1]))


@pytest.mark.parametrize("shape", [(), (5,), (2, 3)])
def test_error_model_batch_shapes(table2, shape):
    rng = np.random.default_rng(10)
    pts = random_workspace_points(rng, int(np.prod(shape, dtype=int))).reshape(shape + (3,))
    for m in dc.MODELS:
        assert dc.position_error(table2, pts, m).shape == shape + (3,)
    assert transfer_coefficients(table2, pts, "linear").shape == shape + (3, 25)


def test_paper_fitted_errors_are_appendix_a_before_minus_ideal():
    """Appendix A's 'before compensation' is the ideal path plus the section 5 fits (to the
    table's 4 decimals), so the fits are what the paper's later figures are built on."""
    from pathlib import Path

    from deltacomp.error_models import paper_fitted_errors

    d = np.genfromtxt(Path(__file__).parent / "data" / "appendix_a.csv", delimiter=",", skip_header=2)
    t = d[:, 0]
    before = d[:, [1, 4, 7]]
    ideal = d[:, [3, 6, 9]]
    assert np.allclose(ideal, dc.paper_trajectory(t), atol=6e-5)
    assert np.max(np.abs(before - ideal - paper_fitted_errors(t))) < 6e-5
    assert paper_fitted_errors(0.0) == pytest.approx([-2.22 * 0.25 * 2.75, -9.35,
                                                      -1.5 * np.sin(np.pi / 18) + 0.03])
    assert paper_fitted_errors(np.zeros((2, 4))).shape == (2, 4, 3)


def test_paper_and_exact_gap_on_the_paper_example(table2, trajectory):
    """The gap the README states: the paper model overstates the error ~2.2x (RMS, 3-D)."""
    from deltacomp.sensitivity import compare_models

    g = compare_models(table2, trajectory, "paper", "exact")
    assert 2.0 < g.a_rms_3d_mm / g.b_rms_3d_mm < 2.5
    assert g.max_3d_index == (0,) and 5.0 < g.max_3d_mm < 5.3
    lin = compare_models(table2, trajectory, "linear", "exact")
    assert lin.max_3d_mm < 0.1 * g.max_3d_mm  # the closed-loop linear model is close to exact
