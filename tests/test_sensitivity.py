"""Sensitivity analyses: source ranking (paper/linear/exact), worst-case clearance, model gap."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from scipy.optimize import minimize

import deltacomp as dc
from deltacomp.error_models import transfer_coefficients
from deltacomp.geometry import ERROR_SOURCES
from deltacomp.kinematics import elbow_centres
from deltacomp.sensitivity import (
    clearance_worst_case,
    compare_models,
    rank_sources,
    source_columns,
)
from conftest import random_errors, random_workspace_points, seeds


# ----------------------------------------------------------------------------- ranking
@pytest.mark.parametrize("model", ["paper", "linear"])
def test_linear_model_contributions_are_the_single_source_errors(model, trajectory):
    """Each contribution equals the model's error of a robot with only that source switched on,
    computed through position_error (not through the ranking's own column slicing)."""
    rng = np.random.default_rng(1)
    robot = dc.DeltaRobot.paper().with_errors(random_errors(rng))
    R = rank_sources(robot, trajectory, model)
    assert R.method == "superposition"
    for k, s in enumerate(ERROR_SOURCES):
        kw = {s: getattr(robot.errors, s)}
        alone = dc.position_error(dc.DeltaRobot.paper().with_errors(**kw), trajectory, model)
        assert np.allclose(R.contributions[k], alone, atol=1e-12)
    assert np.allclose(R.total, dc.position_error(robot, trajectory, model), atol=1e-12)
    assert np.max(np.abs(R.interaction)) < 1e-12
    assert np.sum(R.share) + R.interaction_share == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("method", ["on", "off"])
def test_exact_contributions_tend_to_linear_ones(method, trajectory):
    """On/off contributions of the exact model differ from the linear ones, and from each
    other, by second-order terms: quartering as the errors halve."""
    rng = np.random.default_rng(2)
    e = random_errors(rng, 0.05)
    gaps, inter = [], []
    for s in (1.0, 0.5, 0.25):
        robot = dc.DeltaRobot.paper().with_errors(e.scaled(s))
        ex = rank_sources(robot, trajectory, "exact", method=method)
        lin = rank_sources(robot, trajectory, "linear")
        gaps.append(np.max(np.abs(ex.contributions - lin.contributions)))
        inter.append(np.max(np.abs(ex.interaction)))
        assert np.sum(ex.share) + ex.interaction_share == pytest.approx(1.0, abs=1e-12)
        assert np.allclose(ex.total, dc.position_error(robot, trajectory, "exact"))
    for g in (gaps, inter):
        assert g[0] > 0 and 3.0 < g[0] / g[1] < 5.0 and 3.0 < g[1] / g[2] < 5.0


def test_exact_on_off_definitions(table2, trajectory):
    on = rank_sources(table2, trajectory, "exact", method="on")
    off = rank_sources(table2, trajectory, "exact", method="off")
    k = ERROR_SOURCES.index("dtheta")
    only = dc.DeltaRobot.paper().with_errors(dtheta=0.02)
    without = table2.with_errors(dtheta=0.0)
    assert np.allclose(on.contributions[k], dc.position_error(only, trajectory, "exact"))
    assert np.allclose(off.contributions[k], dc.position_error(table2, trajectory, "exact")
                       - dc.position_error(without, trajectory, "exact"))
    # the cross terms are owned by no single source: opposite signs for on and off here
    assert on.interaction_share * off.interaction_share < 0


def test_paper_finding_driving_error_dominates(table2, trajectory):
    """Shang et al. section 5: the driving error dominates. All three models agree on Table 2."""
    for model, method in [("paper", "on"), ("linear", "on"), ("exact", "on"), ("exact", "off")]:
        R = rank_sources(table2, trajectory, model, method=method)
        assert R.dominant == "dtheta" and R.order[1] == "dalpha"
        assert R.share[ERROR_SOURCES.index("dtheta")] > 0.85
        # every mm-sized source is below 1 % of the total
        for s in ("dr1", "dr2", "da", "dc", "Re", "rho", "dd"):
            assert abs(R.share[ERROR_SOURCES.index(s)]) < 0.01


def test_ranking_order_and_summary(table2, trajectory):
    R = rank_sources(table2, trajectory, "linear")
    assert sorted(R.order) == sorted(ERROR_SOURCES)
    sh = [abs(R.share[ERROR_SOURCES.index(s)]) for s in R.order]
    assert sh == sorted(sh, reverse=True)
    assert R.rank("dtheta") == 1 and R.n_points == len(trajectory)
    d = R.to_dict()
    assert d["dominant"] == "dtheta" and [r["source"] for r in d["sources"]] == list(R.order)
    assert d["sources"][0]["error_unit"] == "rad"
    length = np.linalg.norm(R.contributions, axis=-1)
    assert np.allclose(R.rms_mm, np.sqrt(np.mean(length**2, axis=1)))
    assert R.total_rms_mm == pytest.approx(np.sqrt(np.mean(np.sum(R.total**2, -1))))


def test_ranking_bad_names_and_zero_robot(table2, paper):
    with pytest.raises(dc.DeltaCompError, match="paper, linear, exact"):
        rank_sources(table2, [0, -500, 0], "lin")
    with pytest.raises(dc.DeltaCompError, match="valid methods: on, off"):
        rank_sources(table2, [0, -500, 0], "exact", method="both")
    with pytest.raises(dc.DeltaCompError, match="dr1, dr2, da"):
        source_columns("dx")
    R = rank_sources(paper, [[0, -500, 0]], "linear")
    assert np.all(R.share == 0) and R.total_rms_mm == 0


@pytest.mark.parametrize("shape", [(), (4,), (2, 3)])
def test_ranking_batch_shapes(table2, shape):
    rng = np.random.default_rng(3)
    pts = random_workspace_points(rng, int(np.prod(shape, dtype=int))).reshape(shape + (3,))
    for m in dc.MODELS:
        R = rank_sources(table2, pts, m)
        assert R.contributions.shape == (9,) + shape + (3,)
        assert R.total.shape == shape + (3,) and R.n_points == max(1, int(np.prod(shape)))


def test_ranking_unreachable_raises(table2):
    for m in dc.MODELS:
        with pytest.raises(dc.UnreachableError):
            rank_sources(table2, [[0, -500, 0], [0, -2000, 0]], m)


# ----------------------------------------------------------------------------- clearance
def exact_with_shifted_centres(T0, S, c, iters=8):
    """Exact loop closure |T - S_i| = c_i by Newton's method from T0: independent of the
    library's forward kinematics and of any linearisation (converges to ~1e-13 mm)."""
    T = np.array(T0, dtype=float, copy=True)
    for _ in range(iters):
        u = T[..., None, :] - S
        F = np.sum(u * u, axis=-1) - c**2
        T = T - np.linalg.solve(2.0 * u, F[..., None])[..., 0]
    return T


def clearance_setup(robot, points):
    nom = robot.nominal()
    ch = nom.chains()
    th = nom.inverse(points)
    S0 = elbow_centres(th, ch)
    er = np.stack([np.cos(ch.alpha), np.zeros(3), -np.sin(ch.alpha)], axis=-1)  # joint plane
    ey = np.array([0.0, 1.0, 0.0])
    return S0, ch.c, er, ey


def test_newton_helper_matches_exact_model_for_the_paper_equivalence(table2):
    """Sanity of the brute-force tool: a base-joint shift by Re along the driving arm is the
    paper's equivalence Re -> da, which the library's exact model computes by itself."""
    p = dc.paper_trajectory(np.array([0.0, 1.2, 2.5]))
    S0, c, er, ey = clearance_setup(table2, p)
    robot = dc.DeltaRobot.paper().with_errors(Re=0.3)
    th = robot.nominal().inverse(p)
    b = np.cos(th)[..., None] * er - np.sin(th)[..., None] * ey  # unit vector from A_i to B_i
    T = exact_with_shifted_centres(p, S0 + 0.3 * b, c)
    assert np.allclose(T - p, dc.position_error(robot, p, "exact"), atol=1e-11)


def test_clearance_worst_case_brute_force_exact(table2):
    """Brute force with the exact loop closure: (a) sampled clearance directions never exceed
    the linear worst case (beyond second order), (b) maximising the exact error over all
    directions numerically reaches it, (c) the returned worst directions reach it."""
    rng = np.random.default_rng(4)
    p = dc.paper_trajectory(np.array([0.0, 1.5, 3.0]))
    W = clearance_worst_case(table2, p)
    S0, c, er, ey = clearance_setup(table2, p)
    Re = rho = 0.02
    second_order = 1e-3  # relative: (clearance / arm)-sized terms, here ~1e-4

    def shifts(x):  # x (..., 15): per chain 1 revolute angle, 2 x (polar, azimuth) for balls
        x = x.reshape(x.shape[:-1] + (3, 5))
        phi = x[..., 0]
        rev = Re * (np.cos(phi)[..., None] * er + np.sin(phi)[..., None] * ey)

        def ball(th, ph):
            return rho * np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)

        return rev + ball(x[..., 1], x[..., 2]) - ball(x[..., 3], x[..., 4])

    for k in range(len(p)):
        x = rng.uniform(0, 2 * np.pi, (20000, 15))
        d = exact_with_shifted_centres(np.broadcast_to(p[k], (len(x), 3)), S0[k] + shifts(x), c) - p[k]
        length = np.linalg.norm(d, axis=-1)
        assert length.max() <= W.worst_mm[k] * (1 + second_order)
        assert np.all(np.abs(d).max(axis=0) <= W.worst_xyz_mm[k] * (1 + second_order))
        assert length.max() > 0.6 * W.worst_mm[k]  # random directions do get near it

        def neg(xx):
            T = exact_with_shifted_centres(p[k], S0[k] + shifts(xx), c)
            return -np.linalg.norm(T - p[k])

        best = min(minimize(neg, x[j], method="L-BFGS-B").fun for j in np.argsort(-length)[:2])
        assert -best == pytest.approx(W.worst_mm[k], rel=second_order)

        S = S0[k] + W.revolute_displacement[k] + W.elbow_ball_displacement[k] - W.platform_ball_displacement[k]
        T = exact_with_shifted_centres(p[k], S, c)
        assert np.linalg.norm(T - p[k]) == pytest.approx(W.worst_mm[k], rel=second_order)
        assert np.allclose(T - p[k], W.worst_dP[k], atol=second_order * W.worst_mm[k])
        # the displacements respect the clearance radii and the revolute plane
        assert np.allclose(np.linalg.norm(W.revolute_displacement[k], axis=-1), Re)
        axis = np.stack([np.sin(table2.alpha), np.zeros(3), np.cos(table2.alpha)], -1)
        assert np.allclose(np.sum(W.revolute_displacement[k] * axis, -1), 0, atol=1e-15)


def test_clearance_revolute_only_grid(table2):
    """Revolute clearance only: exhaustive grid over the three in-plane angles (7.5 deg)."""
    p = dc.paper_trajectory(np.array([0.6]))
    W = clearance_worst_case(table2, p, spherical_mm=0.0)
    assert W.worst_mm[0] == pytest.approx(W.revolute_mm[0], rel=1e-15)
    S0, c, er, ey = clearance_setup(table2, p)
    g = np.radians(np.arange(0, 360, 7.5))
    phi = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    rev = 0.02 * (np.cos(phi)[..., None] * er + np.sin(phi)[..., None] * ey)
    d = exact_with_shifted_centres(np.broadcast_to(p[0], (len(phi), 3)), S0[0] + rev, c) - p[0]
    assert np.linalg.norm(d, axis=-1).max() == pytest.approx(W.revolute_mm[0], rel=3e-3)
    assert np.linalg.norm(d, axis=-1).max() <= W.revolute_mm[0] * (1 + 1e-3)


@settings(max_examples=25)
@given(seeds)
def test_clearance_bounds_the_equivalence(seed):
    """The length equivalence is one admissible choice of directions, so the worst case bounds
    it in the linear model; and the bound is linear in the radii."""
    rng = np.random.default_rng(seed)
    robot = dc.DeltaRobot.paper()
    pts = random_workspace_points(rng, 6)
    Re, rho = rng.uniform(0, 0.05, 3), rng.uniform(0, 0.05, 3)
    W = clearance_worst_case(robot, pts, revolute_mm=Re, spherical_mm=rho)
    W1 = clearance_worst_case(robot, pts, revolute_mm=Re, spherical_mm=rho, spherical_ends=1)
    assert np.all(W1.linear_equivalent_mm <= W1.worst_mm * (1 + 1e-12))
    assert np.all(W1.worst_mm <= W.worst_mm * (1 + 1e-12))
    assert np.all(W.worst_mm <= W.revolute_mm + W.spherical_mm + 1e-15)
    assert np.all(np.max(W.worst_xyz_mm, -1) <= W.worst_mm * (1 + 1e-12))
    assert np.all(W.worst_mm <= np.linalg.norm(W.worst_xyz_mm, axis=-1) * (1 + 1e-12))
    W2 = clearance_worst_case(robot, pts, revolute_mm=2 * Re, spherical_mm=2 * rho)
    assert np.allclose(W2.worst_mm, 2 * W.worst_mm)
    # linear_equivalent is the linear model with Re, rho as length errors
    lin = dc.position_error(robot.with_errors(Re=Re, rho=rho), pts, "linear")
    assert np.allclose(W.linear_equivalent, lin, atol=1e-14)


def test_clearance_defaults_and_equivalents(table2, trajectory):
    W = clearance_worst_case(table2, trajectory)
    only = dc.DeltaRobot.paper().with_errors(Re=0.02, rho=0.02)
    assert np.allclose(W.paper_equivalent, dc.position_error(only, trajectory, "paper"))
    assert np.allclose(W.linear_equivalent, dc.position_error(only, trajectory, "linear"))
    assert np.all(W.worst_mm > 2 * W.paper_equivalent_mm)  # what the equivalence hides here
    neg = clearance_worst_case(table2.with_errors(Re=-0.02, rho=(-0.02, 0.02, 0.02)), trajectory)
    assert np.allclose(neg.worst_mm, W.worst_mm)  # radii are |Re|, |rho|


def test_clearance_bad_input(table2):
    with pytest.raises(dc.ParameterError, match=r"revolute_mm.*\(2,\)"):
        clearance_worst_case(table2, [0, -500, 0], revolute_mm=[0.1, 0.2])
    with pytest.raises(dc.ParameterError, match="spherical_mm.*>= 0"):
        clearance_worst_case(table2, [0, -500, 0], spherical_mm=-0.1)
    with pytest.raises(dc.ParameterError, match="spherical_ends"):
        clearance_worst_case(table2, [0, -500, 0], spherical_ends=3)
    with pytest.raises(dc.UnreachableError):
        clearance_worst_case(table2, [[0, -500, 0], [0, -2000, 0]])
    W = clearance_worst_case(table2, [[0, -500, 0], [0, -2000, 0]], unreachable="nan")
    assert np.isfinite(W.worst_mm[0]) and np.isnan(W.worst_mm[1])
    assert np.all(np.isnan(W.revolute_displacement[1]))


@pytest.mark.parametrize("shape", [(), (5,), (2, 3)])
def test_clearance_batch_shapes(table2, shape):
    rng = np.random.default_rng(5)
    pts = random_workspace_points(rng, int(np.prod(shape, dtype=int))).reshape(shape + (3,))
    W = clearance_worst_case(table2, pts)
    assert W.worst_mm.shape == shape and W.worst_xyz_mm.shape == shape + (3,)
    assert W.revolute_displacement.shape == shape + (3, 3)
    flat = clearance_worst_case(table2, pts.reshape(-1, 3))
    assert np.allclose(W.worst_mm.reshape(-1), flat.worst_mm)


# ----------------------------------------------------------------------------- model gap
def test_compare_models(table2, trajectory):
    g = compare_models(table2, trajectory, "paper", "exact")
    d = dc.position_error(table2, trajectory, "exact") - dc.position_error(table2, trajectory, "paper")
    assert np.allclose(g.max_abs_mm, np.abs(d).max(0))
    assert np.allclose(g.rms_mm, np.sqrt(np.mean(d**2, 0)))
    assert g.max_3d_index == (int(np.argmax(np.linalg.norm(d, axis=-1))),)
    # at t = 0: paper dy = -9.308, exact dy = -4.141 (the foundation's numbers)
    assert g.max_abs_mm[1] >= 5.1
    same = compare_models(table2, trajectory, "linear", "linear")
    assert same.max_3d_mm == 0
    with pytest.raises(dc.DeltaCompError, match="valid models"):
        compare_models(table2, trajectory, "paper", "exakt")
