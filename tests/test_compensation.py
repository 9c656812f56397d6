"""Compensation: the paper's iterative scheme, direct, and the curve-fit route (section 5)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

import deltacomp as dc
from deltacomp.compensation import (
    COMPENSATION_REASONS,
    PAPER_BASES,
    PREDICTORS,
    FitBasis,
    compensate,
    compensate_with_fit,
    fit_errors,
    published_paper_fit,
    reached_exact,
)
from conftest import random_workspace_points, seeds
from independent import command_numeric, forward_numeric, paper_fit, paper_inverse


def table2_size_robot(rng: np.random.Generator) -> dc.DeltaRobot:
    """Every one of the 25 errors as large as Table 2's (0.02 mm or rad), random signs."""
    return dc.DeltaRobot.paper().with_errors(dc.ErrorParams.from_vector(0.02 * rng.choice([-1.0, 1.0], 25)))


# --------------------------------------------------------------------------- the numbers
@pytest.mark.parametrize("tol", [1e-6, 1e-9])
@pytest.mark.parametrize("predictor", ["paper", "exact"])
def test_paper_example_converges(table2, trajectory, predictor, tol):
    res = compensate(table2, trajectory, predictor, tol=tol)
    assert res.converged.all() and (res.reason == 0).all()
    assert res.residual_norm.max() < tol
    assert res.iterations.max() <= 10 and res.iterations.min() >= 1
    # the residual is what the predictor predicts at the biased target
    pred = res.target + dc.position_error(table2, res.target, predictor) - trajectory
    assert np.allclose(pred, res.residual, atol=1e-12)
    assert np.allclose(res.theta, table2.nominal().inverse(res.target), atol=0, rtol=0)


@settings(max_examples=25, deadline=None)
@given(seeds)
def test_random_robots_converge(seed):
    rng = np.random.default_rng(seed)
    robot = table2_size_robot(rng)
    pts = random_workspace_points(rng, 16)
    for predictor in ("paper", "exact"):
        res = compensate(robot, pts, predictor, tol=1e-6)
        assert res.residual_norm.max() <= 1e-6, predictor
        assert res.iterations.max() <= 10, predictor
    # the exact scheme really puts the tool there
    assert np.abs(reached_exact(robot, res.theta) - pts).max() <= 1e-6


@settings(max_examples=15, deadline=None)
@given(seeds)
def test_direct_agrees_with_iterative_exact(seed):
    rng = np.random.default_rng(seed)
    robot = table2_size_robot(rng)
    pts = random_workspace_points(rng, 16)
    d = compensate(robot, pts, "direct")
    e = compensate(robot, pts, "exact")
    gap = np.linalg.norm(reached_exact(robot, d.theta) - reached_exact(robot, e.theta), axis=-1)
    assert gap.max() <= 1e-9
    assert (d.iterations == 1).all() and d.converged.all()


def test_direct_agrees_on_paper_example(table2, trajectory):
    d = compensate(table2, trajectory, "direct")
    e = compensate(table2, trajectory, "exact")
    gap = np.linalg.norm(reached_exact(table2, d.theta) - reached_exact(table2, e.theta), axis=-1)
    assert gap.max() <= 1e-9


def test_exact_compensation_checked_by_independent_forward(table2, trajectory):
    res = compensate(table2, trajectory[::10], "exact")
    for p, th in zip(trajectory[::10], res.theta):
        assert np.linalg.norm(forward_numeric(table2, th, p) - p) < 1e-8
        # and it is the command a root finder finds from scratch
        assert np.abs(command_numeric(table2, p) - th).max() < 1e-9


def test_first_step_is_the_papers_bias(table2, trajectory):
    """Q_1 = P - dP(P) (section 4.2), and one step with the paper model gives the paper's
    published 38.0 / 57.4 deg (section 5, Fig. 9) to 0.05 deg."""
    res = compensate(table2, trajectory, "paper", max_iter=1, on_failure="report")
    assert np.allclose(res.target, trajectory - dc.position_error(table2, trajectory, "paper"), atol=1e-12)
    deg = np.degrees(res.theta)
    assert np.abs(deg[0] - 38.0).max() < 0.05 and np.abs(deg[-1] - 57.4).max() < 0.05
    assert (res.iterations == 1).all() and not res.converged.any() and (res.reason == 1).all()


def test_nominal_robot_needs_no_iteration(paper, trajectory):
    for predictor in PREDICTORS:
        res = compensate(paper, trajectory, predictor)
        assert np.allclose(res.theta, res.theta_nominal, atol=1e-12)
        if predictor != "direct":
            assert (res.iterations == 0).all()
    nominal_deg = np.degrees(res.theta_nominal[[0, -1], 0])
    assert np.allclose(nominal_deg, np.degrees([paper_inverse(trajectory[0])[0],
                                                paper_inverse(trajectory[-1])[0]]), atol=1e-9)


@pytest.mark.parametrize("shape", [(3,), (5, 3), (2, 4, 3), (1, 1, 3)])
def test_batch_shapes(table2, shape):
    rng = np.random.default_rng(1)
    pts = random_workspace_points(rng, int(np.prod(shape[:-1]))).reshape(shape)
    res = compensate(table2, pts, "exact")
    assert res.theta.shape == shape and res.residual.shape == shape
    assert res.iterations.shape == shape[:-1] and res.converged.shape == shape[:-1]
    flat = compensate(table2, pts.reshape(-1, 3), "exact")
    assert np.array_equal(flat.theta.reshape(shape), res.theta)


def test_inputs_not_mutated(table2, trajectory):
    p = trajectory.copy()
    compensate(table2, p, "paper")
    assert np.array_equal(p, trajectory)


# --------------------------------------------------------------------------- failures by index
def test_non_convergence_reported_by_index(table2, trajectory):
    pts = trajectory[:4].reshape(2, 2, 3)
    with pytest.raises(dc.ConvergenceError, match=r"4 of 4 .*index \(0, 0\).*did not converge"):
        compensate(table2, pts, "exact", max_iter=2)
    res = compensate(table2, pts, "exact", max_iter=2, on_failure="report")
    assert (res.reason == 1).all() and not res.converged.any()
    assert (res.iterations == 2).all() and (res.residual_norm > 1e-9).all()
    assert np.isfinite(res.theta).all()  # the last iterate, flagged
    assert [f[0] for f in res.failures()] == [(0, 0), (0, 1), (1, 0), (1, 1)]


def test_unreachable_point_reported_by_index(table2, trajectory):
    pts = np.array(trajectory[:6]).reshape(2, 3, 3)
    pts[1, 2] = [0.0, -100.0, 0.0]  # above the workspace
    with pytest.raises(dc.UnreachableError, match=r"1 of 6 .*index \(1, 2\).*outside the nominal") as ei:
        compensate(table2, pts, "paper")
    assert ei.value.indices == [(1, 2)]
    res = compensate(table2, pts, "paper", on_failure="report")
    assert res.reason[1, 2] == 2 and np.isnan(res.theta[1, 2]).all()
    ok = np.ones((2, 3), bool)
    ok[1, 2] = False
    assert res.converged[ok].all() and np.isfinite(res.theta[ok]).all()


def _top_of_workspace(robot) -> float:
    ys = np.linspace(-300.0, -100.0, 20001)
    pts = np.stack([np.zeros_like(ys), ys, np.zeros_like(ys)], axis=-1)
    return float(ys[robot.nominal().solve_inverse(pts).reachable].max())


def test_biased_target_leaving_the_workspace(table2):
    """Near the top of the workspace the paper model's bias (it predicts the tool too low)
    pushes the target above the reachable region."""
    y_top = _top_of_workspace(table2)
    pts = np.array([[0.0, -500.0, 0.0], [0.0, y_top - 0.5, 0.0]])
    assert table2.nominal().solve_inverse(pts).reachable.all()
    with pytest.raises(dc.UnreachableError, match=r"index \(1,\).*left the nominal robot's workspace"):
        compensate(table2, pts, "paper")
    res = compensate(table2, pts, "paper", on_failure="report")
    assert res.reason.tolist() == [0, 3]
    assert np.isnan(res.theta[1]).all() and np.isnan(res.target[1]).all()


def test_custom_predictor_and_its_failures(table2, trajectory):
    def exact(q):
        return dc.position_error(table2, q, "exact", unreachable="nan")

    a = compensate(table2, trajectory, exact)
    b = compensate(table2, trajectory, "exact")
    # the named predictor runs in the compiled kernel (when numba is there): same scheme, same
    # iterations, angles equal to rounding
    assert a.predictor == "exact" and np.allclose(a.theta, b.theta, rtol=0, atol=1e-13)
    assert np.array_equal(a.iterations, b.iterations) and np.array_equal(a.reason, b.reason)

    def wild(q):  # pushes every target 1 m away
        return np.full_like(q, -1000.0)

    res = compensate(table2, trajectory[:3], wild, on_failure="report")
    assert (res.reason == 3).all()

    def cannot(q):
        return np.full_like(q, np.nan)

    res = compensate(table2, trajectory[:3], cannot, on_failure="report")
    assert (res.reason == 4).all() and res.failures()[0][2] == COMPENSATION_REASONS[4]
    with pytest.raises(dc.DeltaCompError, match=r"expected an output of shape \(3, 3\), got \(3,\)"):
        compensate(table2, trajectory[:3], lambda q: q[:, 0])


def test_direct_unreachable_for_the_actual_robot():
    robot = dc.DeltaRobot.paper().with_errors(dc=-5.0)  # shorter driven arms
    ys = np.linspace(-620.0, -560.0, 6001)
    pts = np.stack([np.zeros_like(ys), ys, np.zeros_like(ys)], axis=-1)
    nominal_ok = robot.nominal().solve_inverse(pts).reachable
    actual_ok = robot.solve_inverse(pts).reachable
    p = pts[nominal_ok & ~actual_ok][:1]
    assert len(p) == 1
    res = compensate(robot, p, "direct", on_failure="report")
    assert res.reason.tolist() == [5] and np.isnan(res.theta).all()


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(predictor="nonsense"), "valid predictors: paper, linear, exact, direct"),
        (dict(tol=0.0), "tol"),
        (dict(tol=float("nan")), "tol"),
        (dict(max_iter=-1), "max_iter"),
        (dict(max_iter=1.5), "max_iter"),
        (dict(on_failure="ignore"), "on_failure"),
        (dict(predictor=3), "predictor"),
    ],
)
def test_bad_arguments(table2, kw, match):
    with pytest.raises(dc.DeltaCompError, match=match):
        compensate(table2, [0.0, -500.0, 0.0], **kw)


def test_bad_points_shape(table2):
    with pytest.raises(dc.ShapeError, match=r"\(\.\.\., 3\)"):
        compensate(table2, np.zeros((4, 2)), "exact")


# --------------------------------------------------------------------------- curve fits
def test_published_fit_is_the_papers_curves():
    t = np.linspace(0, 3, 31)
    assert np.allclose(published_paper_fit().evaluate(t), paper_fit(t), atol=1e-12)
    assert np.allclose(published_paper_fit().evaluate(t), dc.error_models.paper_fitted_errors(t), atol=1e-12)
    assert published_paper_fit().evaluate(np.zeros((2, 2))).shape == (2, 2, 3)


def test_fit_recovers_known_coefficients():
    rng = np.random.default_rng(7)
    t = np.linspace(0, 3, 31)
    bases = (FitBasis.polynomial(4), FitBasis.fourier(3, period_s=3.0), FitBasis(2, 1))
    coefs = [rng.normal(size=b.n_terms) for b in bases]
    # data written out term by term, not through FitBasis.design
    w = 2 * np.pi / 3
    dx = sum(coefs[0][k] * t**k for k in range(5))
    dy = coefs[1][0] + sum(coefs[1][2 * k - 1] * np.sin(k * w * t) + coefs[1][2 * k] * np.cos(k * w * t)
                           for k in range(1, 4))
    dz = coefs[2][0] + coefs[2][1] * t + coefs[2][2] * t**2 + coefs[2][3] * np.sin(w * t) + coefs[2][4] * np.cos(w * t)
    data = np.stack([dx, dy, dz], axis=-1)
    fit = fit_errors(t, data, bases)
    for got, want in zip(fit.coefficients, coefs):
        assert np.allclose(got, want, atol=1e-9)
    assert fit.residual_max.max() < 1e-9
    assert fit_errors(t, data, FitBasis.polynomial(2)).bases == (FitBasis(2),) * 3


def test_fit_residuals_of_the_papers_curves(table2, trajectory):
    """Against the paper model: the x fit is off by 2.22 * 0.25 * 2.75 mm at t = 0, where the
    model's dx vanishes by symmetry; between 0.3 and 2.7 s all fits follow within 0.65 mm."""
    t = dc.paper_times()
    e = dc.position_error(table2, trajectory, "paper")
    pub = published_paper_fit().with_data(t, e)
    assert abs(e[0, 0]) < 1e-12
    assert pub.residual_max[0] == pytest.approx(2.22 * 0.25 * 2.75, abs=1e-9)
    assert pub.residual_max[1] < 0.1 and pub.residual_max[2] < 0.7
    inner = (t > 0.25) & (t < 2.75)
    assert np.abs(pub.residual[inner]).max() < 0.65
    ours = fit_errors(t, e, PAPER_BASES)
    # least squares beats the published coefficients in the same bases
    assert (ours.residual_rms <= pub.residual_rms + 1e-12).all()
    assert np.allclose(ours.residual_rms, np.sqrt(np.mean((ours.evaluate(t) - e) ** 2, axis=0)))
    assert len(ours.describe()) == 3 and ours.describe()[1].startswith("dy = ")


def test_compensate_with_fit_is_eq_14(table2, trajectory):
    """Eq. (14): command the nominal inverse of P - fit(t); with the paper's curves chain 2
    gives the published 38.0 / 57.4 deg (Fig. 9) to 0.1 deg."""
    t = dc.paper_times()
    res = compensate_with_fit(table2, trajectory, t, published_paper_fit())
    want = np.array([paper_inverse(p) for p in trajectory - paper_fit(t)])
    assert np.allclose(res.theta, want, atol=1e-10)
    assert np.allclose(res.target, trajectory - paper_fit(t))
    assert np.allclose(res.error_before, paper_fit(t)) and (res.residual == 0).all()
    deg = np.degrees(res.theta)
    assert abs(deg[0, 1] - 38.0) < 0.1 and abs(deg[-1, 1] - 57.4) < 0.1
    assert res.converged.all() and (res.iterations == 1).all()


def test_compensate_with_fit_failures(table2):
    far = dc.compensation.ErrorFit(
        (FitBasis(0),) * 3, (np.array([0.0]), np.array([-500.0]), np.array([0.0])), "far")
    with pytest.raises(dc.UnreachableError, match=r"index \(0,\).*left the nominal"):
        compensate_with_fit(table2, [[0.0, -500.0, 0.0]], [0.0], far)
    with pytest.raises(dc.DeltaCompError, match="one time per point"):
        compensate_with_fit(table2, [[0.0, -500.0, 0.0]], [0.0, 1.0], far)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: FitBasis(-1, 0), "no terms"),
        (lambda: FitBasis(-2), "degree"),
        (lambda: FitBasis(1, -1), "harmonics"),
        (lambda: FitBasis(1, 1, period_s=0.0), "period_s"),
        (lambda: FitBasis(1.5), "integer"),
        (lambda: fit_errors([0.0, 1.0], np.zeros((2, 3)), FitBasis(2)), "only determine 2"),
        (lambda: fit_errors([0.0, 1.0], np.zeros((3, 3))), r"\(n, 3\)"),
        (lambda: fit_errors([0.0, 1.0, 2.0], np.full((3, 3), np.nan), FitBasis(1)), "finite"),
    ],
)
def test_fit_bad_input(make, match):
    with pytest.raises(dc.DeltaCompError, match=match):
        make()


def test_fourier_terms():
    b = FitBasis.fourier(2, period_s=1.5)
    assert b.term_names() == ["1", "sin(2pi*1*t/1.5)", "cos(2pi*1*t/1.5)", "sin(2pi*2*t/1.5)",
                              "cos(2pi*2*t/1.5)"]
    A = b.design([0.375])
    assert np.allclose(A, [[1.0, 1.0, 0.0, 0.0, -1.0]], atol=1e-12)


def test_compiled_exact_path_matches_numpy_loop():
    """compensate(..., 'exact') runs in the compiled kernel when numba is there; it must give
    the NumPy loop's result: iterations, reasons, NaN pattern, angles to rounding."""
    from deltacomp import kinematics

    if kinematics.backend() != "numba":
        pytest.skip("numba backend not in use")
    rng = np.random.default_rng(11)
    robot = dc.DeltaRobot.paper().with_errors(dc.ErrorParams.from_vector(rng.uniform(-0.02, 0.02, 25)))
    pts = np.concatenate([
        dc.paper_trajectory(dc.paper_times()),
        [[0.0, -2000.0, 0.0]],                       # outside the workspace: reason 2
        [[-200.0, -550.0, -100.0]],                  # ... for chains 2 and 3 only
        [[0.0, 300.0, 0.0]],                         # ... in the other assembly mode only
        [[0.0, -599.9, 0.0], [0.0, -350.0, 0.0]],    # near the boundary
    ])
    fast = compensate(robot, pts, "exact", on_failure="report", max_iter=20)
    kinematics.set_backend("numpy")
    try:
        ref = compensate(robot, pts, "exact", on_failure="report", max_iter=20)
    finally:
        kinematics.set_backend(None)
    assert np.array_equal(fast.reason, ref.reason)
    assert fast.reason[31:34].tolist() == [2, 2, 2]
    assert np.array_equal(fast.iterations, ref.iterations)
    for f in ("theta", "theta_nominal", "target", "error_before", "residual"):
        a, b = getattr(fast, f), getattr(ref, f)
        assert np.array_equal(np.isnan(a), np.isnan(b)), f
        assert np.allclose(a, b, rtol=0, atol=1e-9, equal_nan=True), f
    # one point of shape (3,) takes the scalar kernel: same answers, scalar shapes
    for k in (0, 31):
        one = compensate(robot, pts[k], "exact", on_failure="report", max_iter=20)
        assert one.theta.shape == (3,) and one.iterations.shape == ()
        assert int(one.reason) == int(fast.reason[k]) and int(one.iterations) == int(fast.iterations[k])
        assert np.allclose(one.theta, fast.theta[k], rtol=0, atol=1e-12, equal_nan=True)
        assert np.allclose(one.residual, fast.residual[k], rtol=0, atol=1e-9, equal_nan=True)


def test_compiled_direct_path_matches_numpy_route():
    """'direct' runs in three compiled passes when numba is there; same reasons, NaN pattern and
    numbers as the NumPy route, for converged points, points outside the nominal workspace
    (reason 2) and points the actual robot cannot reach (reason 5)."""
    from deltacomp import kinematics

    if kinematics.backend() != "numba":
        pytest.skip("numba backend not in use")
    rng = np.random.default_rng(12)
    errors = dc.ErrorParams.from_vector(rng.uniform(-0.02, 0.02, 25))
    robot = dc.DeltaRobot.paper().with_errors(errors).with_errors(dc=-5.0)
    ys = np.linspace(-620.0, -560.0, 601)
    line = np.stack([np.zeros_like(ys), ys, np.zeros_like(ys)], axis=-1)
    pts = np.concatenate([dc.paper_trajectory(dc.paper_times()), line,
                          [[0.0, -2000.0, 0.0], [900.0, -500.0, 0.0],
                           [-200.0, -550.0, -100.0], [0.0, -500.0, 0.0]]]).reshape(-1, 2, 3)
    fast = compensate(robot, pts, "direct", on_failure="report")
    kinematics.set_backend("numpy")
    try:
        ref = compensate(robot, pts, "direct", on_failure="report")
    finally:
        kinematics.set_backend(None)
    assert {0, 2, 5} <= set(fast.reason.ravel().tolist())
    assert fast.theta.shape == pts.shape and fast.iterations.shape == pts.shape[:-1]
    assert np.array_equal(fast.reason, ref.reason)
    assert np.array_equal(fast.iterations, ref.iterations)
    assert np.array_equal(fast.converged, ref.converged)
    for f in ("theta", "theta_nominal", "target", "error_before", "residual"):
        a, b = getattr(fast, f), getattr(ref, f)
        assert np.array_equal(np.isnan(a), np.isnan(b)), f
        assert np.allclose(a, b, rtol=0, atol=1e-9, equal_nan=True), f
    assert np.nanmax(np.abs(fast.residual)) < 1e-9


def test_direct_reports_a_residual_above_tol():
    """'direct' is exact up to rounding; a tolerance below that is reported as not converged
    (reason 1, the angles kept), on both backends, not passed on as converged."""
    from deltacomp import kinematics

    robot = dc.DeltaRobot.paper_table2()
    pts = dc.paper_trajectory(dc.paper_times())[:5]
    for backend in ("numpy", None):
        with kinematics.use_backend(backend):
            ok = compensate(robot, pts, "direct")
            assert ok.converged.all() and (np.linalg.norm(ok.residual, axis=-1) < 1e-9).all()
            tight = compensate(robot, pts, "direct", tol=1e-300, on_failure="report")
            assert (tight.reason == 1).all() and not tight.converged.any()
            assert np.allclose(tight.theta, ok.theta, atol=0) and np.isfinite(tight.residual).all()
            with pytest.raises(dc.DeltaCompError, match="did not converge"):
                compensate(robot, pts, "direct", tol=1e-300)


def test_a_callable_named_direct_is_used_as_a_predictor():
    """A user's predictor whose __name__ is 'direct' is their predictor, not the built-in route."""
    robot = dc.DeltaRobot.paper_table2()
    pts = dc.paper_trajectory(dc.paper_times())[:4]

    def direct(q):
        return np.zeros_like(q)  # "no error": the scheme stops at once with the nominal command

    res = compensate(robot, pts, direct)
    assert res.predictor == "direct" and (res.iterations == 0).all()
    np.testing.assert_allclose(res.theta, robot.nominal().inverse(pts), atol=1e-12)
