"""Kinematics: Table 1 chain vs eq. (6), inverse/forward, reachability, conditioning."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import deltacomp as dc
from deltacomp import kinematics as kin
from conftest import any_robot, random_robot, random_workspace_points, seeds


@given(seeds)
def test_table1_chain_equals_eq6(seed):
    rng = np.random.default_rng(seed)
    n = 20
    th1, th2, th3, th4, th5 = rng.uniform(-np.pi, np.pi, (5, n))
    par = dict(r1=rng.uniform(50, 300), r2=rng.uniform(20, 200), a=rng.uniform(50, 300),
               c=rng.uniform(100, 800), d=rng.uniform(0, 100), alpha=rng.uniform(-np.pi, np.pi))
    T = kin.dh_chain(th1, th2, th3, theta4=th4, theta5=th5, **par)
    p = kin.chain_point_closed_form(th1, th2, th3, **par)
    assert np.allclose(T[..., :3, 3], p, atol=1e-9)
    # rotation part of eq. (3): R(y, th4) R(x, th5)
    R = (kin.rot("y", th4) @ kin.rot("x", th5))[..., :3, :3]
    assert np.allclose(T[..., :3, :3], R, atol=1e-12)
    assert np.allclose(T[..., 3, :], [0, 0, 0, 1])


def test_eq2_rotation_matrix():
    a = 0.3
    R = kin.rot("y", a)
    expected = np.array([[np.cos(a), 0, np.sin(a), 0], [0, 1, 0, 0], [-np.sin(a), 0, np.cos(a), 0], [0, 0, 0, 1]])
    assert np.allclose(R, expected)


@pytest.mark.parametrize("y, deg", [(-500.0, 40.54), (-560.0, 59.80)])
def test_paper_driving_angles(paper, y, deg):
    theta = np.degrees(paper.inverse([0.0, y, 0.0]))
    assert theta.shape == (3,)
    assert np.allclose(theta, deg, atol=0.005)


def test_inward_branch(paper):
    th = np.degrees(paper.inverse([0.0, -500.0, 0.0], branch="inward"))
    assert np.allclose(th, 139.458, atol=1e-3)
    assert np.allclose(paper.forward(np.radians(th)), [0, -500, 0], atol=1e-9)


def test_inverse_matches_paper_quadratic(paper):
    """Our atan2/acos form against the paper's tan-half-angle quadratic (section 4.2)."""
    rng = np.random.default_rng(1)
    pts = random_workspace_points(rng, 200)
    theta = paper.inverse(pts)
    for i, al in enumerate(paper.alpha):
        x, y, z = pts.T
        tx, ty, tz = x * np.cos(al) - z * np.sin(al), paper.d + y, x * np.sin(al) + z * np.cos(al)
        th3 = np.arcsin(-tz / paper.c)
        b0, k0, a = paper.c * np.cos(th3), tx - paper.r1 + paper.r2, paper.a
        t2 = b0**2 - k0**2 - a**2 - ty**2 - 2 * a * k0
        t1 = -4 * a * ty
        t0 = b0**2 - k0**2 - a**2 - ty**2 + 2 * a * k0
        th1 = 2 * np.arctan((-t1 + np.sqrt(t1**2 - 4 * t2 * t0)) / (2 * t2))
        assert np.allclose(theta[:, i], th1, atol=1e-10)


@given(seeds)
def test_forward_inverse_round_trip_with_errors(seed):
    rng = np.random.default_rng(seed)
    robot = random_robot(rng, scale=rng.choice([0.0, 0.02, 0.2]))
    pts = random_workspace_points(rng, 50)
    theta = robot.inverse(pts)
    assert np.max(np.abs(robot.forward(theta) - pts)) < 1e-9
    # and the other way round, from angles near the working region
    th = theta + rng.uniform(-0.05, 0.05, theta.shape)
    p = robot.forward(th)
    assert np.max(np.abs(robot.inverse(p) - th)) < 1e-10


@given(seeds)
def test_every_reachable_point_round_trips_on_any_robot(seed):
    """Random geometry and errors, points in a wide box above and below the base: whatever the
    inverse calls reachable, the forward kinematics returns (no other assembly mode passes).
    Tolerance 1e-9 mm, or 1e-9 mm / |det| near a parallel singularity (|det| of the unit arm
    directions; measured over 400 seeds x 2000 points: |err| |det| <= 1.3e-10 mm, and
    |err| <= 6.6e-11 mm where |det| > 0.05)."""
    rng = np.random.default_rng(seed)
    robot = any_robot(rng)
    pts = rng.uniform([-900, -1300, -900], [900, 600, 900], (400, 3))
    res = robot.solve_inverse(pts)
    ok = res.reachable
    assert (res.reason[~ok] != 0).any(axis=-1).all()
    fw = robot.solve_forward(res.theta[ok])
    par = kin.pose_conditioning(pts[ok], res.theta[ok], robot.chains()).parallel
    # refused only as near a parallel singularity (reason 4, seed 51106: |det| 2.6e-6, bound
    # 1.2e-6 mm), with its bound stated
    assert np.isin(fw.reason, [0, 4]).all() and (par[fw.reason == 4] < 1e-4).all()
    assert (fw.bound[fw.reason == 4] > kin.FORWARD_RTOL * robot.c).all()
    acc = fw.reachable
    err = np.max(np.abs(fw.points[acc] - pts[ok][acc]), axis=-1, initial=0.0)
    assert np.all(err <= np.maximum(1e-9, 1e-9 / par[acc]))
    assert np.all(np.linalg.norm(fw.points[acc] - pts[ok][acc], axis=-1) <= fw.bound[acc])


def test_other_assembly_mode_is_named():
    """Points every chain reaches with the platform above the plane of the elbows: reason 4 on
    all chains, on both backends and in the one-point kernel; before, ik returned angles that fk
    mapped 180-700 mm away."""
    paper = dc.DeltaRobot.paper()
    offset = dc.DeltaRobot(r1=206.18585170089807, r2=27.31762656503323, a=281.00741878115286,
                           c=354.2384390670251, d=146.38238496475884)
    for robot, p in ((paper, [0.0, 300.0, 0.0]), (offset, [-39.856, -247.991, 88.039])):
        for backend in ("numpy", None):
            with kin.use_backend(backend):
                res = robot.solve_inverse(np.array([p, [0.0, -500.0, 0.0]]))
                assert res.reason[0].tolist() == [4, 4, 4] and not res.reachable[0]
                assert np.isnan(res.theta[0]).all() and res.reachable[1]
                with pytest.raises(dc.UnreachableError, match="the other assembly mode"):
                    robot.inverse(p)
                assert np.isnan(robot.inverse(p, unreachable="nan")).all()


def test_base_plane_grid_is_consistent_on_both_backends(paper):
    """On the plane y = 0 the plane of the elbows can be vertical: the working mode is fixed by
    its orientation at home, not by "below" at each pose, so rounding cannot flip it. Every
    accepted point round-trips; the backends give the same reasons (review: before, 109-149 of
    the 81 x 81 grid were accepted and sent 1-700 mm away)."""
    g = np.stack(np.meshgrid(np.linspace(-700, 700, 81), [0.0], np.linspace(-700, 700, 81)), -1)
    g = g.reshape(-1, 3)
    g = np.concatenate([g, [[-312.2768802533862, 1.42e-14, 8.019750918778037]]])
    reasons = []
    for backend in ("numpy", None):
        with kin.use_backend(backend):
            res = paper.solve_inverse(g)
            ok = res.reachable
            assert 0 < ok.sum() < len(g) and (res.reason == 4).all(axis=-1).any()
            fw = paper.solve_forward(res.theta[ok])
            assert fw.reachable.all() and np.abs(fw.points - g[ok]).max() < 1e-9
            reasons.append(res.reason)
    assert np.array_equal(*reasons)


def test_coincident_elbow_centres_are_degenerate(paper):
    """r1 = r2 and all arms vertical: the three sphere centres coincide and the tool may be
    anywhere on a sphere. The forward names it (reason 2) instead of returning a point."""
    for backend in ("numpy", None):
        with kin.use_backend(backend):
            res = paper.solve_forward(np.radians([90.0, 90.0, 90.0]))
            assert res.reason.tolist() == 2 and np.isnan(res.points).all()
            with pytest.raises(dc.UnreachableError, match="coincide"):
                paper.forward(np.radians([90.0, 90.0, 90.0]))


def test_non_finite_input_is_named(paper):
    for backend in ("numpy", None):
        with kin.use_backend(backend):
            with pytest.raises(dc.UnreachableError, match="not finite"):
                paper.inverse([np.nan, -500.0, 0.0])
            with pytest.raises(dc.UnreachableError, match="not finite"):
                paper.forward([np.inf, 0.5, 0.5])


def test_passive_angles_reproduce_eq6():
    rng = np.random.default_rng(2)
    robot = random_robot(rng)
    pts = random_workspace_points(rng, 30)
    res = robot.solve_inverse(pts)
    ch = robot.chains()
    for i in range(3):
        p = kin.chain_point_closed_form(
            res.theta[:, i] + ch.dtheta[i], res.theta2[:, i], res.theta3[:, i],
            r1=ch.r1[i], r2=ch.r2[i], a=ch.a[i], c=ch.c[i], d=ch.D[0], alpha=ch.alpha[i])
        assert np.allclose(p, pts, atol=1e-9)


@pytest.mark.parametrize("shape", [(), (4,), (2, 3), (2, 1, 3)])
def test_batch_shapes(paper, shape):
    rng = np.random.default_rng(3)
    pts = random_workspace_points(rng, int(np.prod(shape, dtype=int))).reshape(shape + (3,))
    theta = paper.inverse(pts)
    assert theta.shape == shape + (3,)
    back = paper.forward(theta)
    assert back.shape == shape + (3,)
    assert np.allclose(back, pts, atol=1e-9)
    res = paper.solve_inverse(pts)
    assert res.reachable.shape == shape and res.reason.shape == shape + (3,)
    flat = paper.inverse(pts.reshape(-1, 3)).reshape(shape + (3,))
    assert np.array_equal(flat, theta)
    cond = dc.conditioning(paper, pts, theta)
    assert cond.cond.shape == shape


def test_many_robots_broadcast():
    """Leading dimensions of the parameters index robots: (N, 1, 3) x (M, 3) -> (N, M, 3)."""
    rng = np.random.default_rng(4)
    robots = [random_robot(rng) for _ in range(4)]
    stacked = dc.ChainArrays(*(np.stack([getattr(r.chains(), f) for r in robots])[:, None, :]
                               for f in dc.ChainArrays._fields))
    pts = random_workspace_points(rng, 6)
    th = kin.inverse(pts, stacked)
    assert th.shape == (4, 6, 3)
    for k, r in enumerate(robots):
        assert np.allclose(th[k], r.inverse(pts), atol=1e-13)
    assert np.allclose(kin.forward(th, stacked), np.broadcast_to(pts, (4, 6, 3)), atol=1e-9)


@pytest.mark.parametrize("bad", [[1.0, 2.0], [[1.0, 2.0, 3.0, 4.0]], 5.0])
def test_shape_errors_quote_shapes(paper, bad):
    with pytest.raises(dc.ShapeError, match=r"expected shape \(\.\.\., 3\), got"):
        paper.inverse(bad)
    with pytest.raises(dc.ShapeError):
        paper.forward(bad)


def test_unreachable_raises_with_indices_and_chains(paper):
    pts = np.array([[0, -500, 0], [900, -500, 0], [0, -500, 0], [0, -100, 0]], float)
    with pytest.raises(dc.UnreachableError) as exc:
        paper.inverse(pts)
    e = exc.value
    assert e.count == 2
    assert e.indices == [(1,), (3,)]
    assert e.chains[0] == [1, 2, 3] and "too far" in e.reasons[0]
    assert "too close" in e.reasons[1]
    assert "index (1,)" in str(e) and "900" in str(e)


def test_unreachable_nan_option(paper):
    pts = np.array([[0, -500, 0], [0, -2000, 0]], float)
    th = paper.inverse(pts, unreachable="nan")
    assert np.all(np.isfinite(th[0])) and np.all(np.isnan(th[1]))
    res = paper.solve_inverse(pts)
    assert res.reachable.tolist() == [True, False]
    assert res.reason[1].tolist() == [2, 2, 2]


def test_lateral_reason(paper):
    # far along z: chain 1's plane is z = 0, |z| > c
    res = paper.solve_inverse([0.0, -300.0, 450.0])
    assert res.reason[0] == 1


def test_mask_option_returns_nan_and_the_reachable_mask(paper):
    pts = np.array([[[0.0, -500.0, 0.0], [900.0, -500.0, 0.0]], [[0.0, 300.0, 0.0], [10.0, -480.0, 5.0]]])
    for backend in ("numpy", None):
        with kin.use_backend(backend):
            theta, ok = paper.inverse(pts, unreachable="mask")
            assert ok.tolist() == [[True, False], [False, True]] and ok.dtype == bool
            assert np.isnan(theta[~ok]).any(axis=-1).all() and np.isfinite(theta[ok]).all()
            p, fok = paper.forward(np.where(ok[..., None], theta, np.nan), unreachable="mask")
            assert fok.tolist() == ok.tolist()
            np.testing.assert_allclose(p[ok], pts[ok], atol=1e-9)
            one, one_ok = paper.inverse(pts[0, 0], unreachable="mask")
            assert one.shape == (3,) and bool(one_ok)
    with pytest.raises(ValueError, match="'raise', 'nan' or 'mask'"):
        paper.inverse(pts, unreachable="skip")


def test_forward_unreachable():
    short = dc.DeltaRobot(c=150.0)  # elbows 346 mm apart at theta = 0, driven arms 150 mm
    th = np.array([[1.2, 1.2, 1.2], [0.0, 0.0, 0.0]])
    with pytest.raises(dc.UnreachableError, match="cannot meet"):
        short.forward(th)
    res = short.solve_forward(th)
    assert res.reachable.tolist() == [True, False]
    assert np.all(np.isnan(res.points[1]))


def test_forward_jacobian_vs_finite_differences(paper):
    rng = np.random.default_rng(5)
    robot = random_robot(rng)
    pts = random_workspace_points(rng, 10)
    theta = robot.inverse(pts)
    JP, Jt = kin.loop_jacobian(pts, theta, robot.chains())
    J = -np.linalg.solve(JP, np.eye(3) * Jt[..., None, :])
    h = 1e-6
    for k in range(3):
        dth = np.zeros(3)
        dth[k] = h
        fd = (robot.forward(theta + dth) - robot.forward(theta - dth)) / (2 * h)
        assert np.allclose(J[..., :, k], fd, rtol=1e-6, atol=1e-6)


def test_conditioning_flags_singularities(paper):
    pts = np.array([[0.0, -500.0, 0.0]])
    c = dc.conditioning(paper, pts)
    assert 1.0 <= c.cond[0] < 10 and 0 < c.parallel[0] <= 1 and 0 < c.serial[0] <= 1
    # at the bottom of the workspace the arms stretch: serial measure drops toward 0
    deep = np.array([[0.0, -590.0, 0.0]])
    th = paper.inverse(deep)
    c2 = dc.conditioning(paper, deep, th)
    assert c2.serial[0] < c.serial[0] and c2.cond[0] > c.cond[0]


def test_conditioning_and_amplification_take_the_robot_first(paper):
    """``dc.conditioning(robot, points)``; the earlier ``(points, theta, chains)`` form warns."""
    pts = dc.paper_trajectory(dc.paper_times())
    th = paper.inverse(pts)
    new = dc.conditioning(paper, pts)
    with pytest.warns(DeprecationWarning, match="conditioning\\(robot, points"):
        old = dc.conditioning(pts, th, paper.chains())
    assert np.array_equal(new.cond, old.cond)
    with pytest.warns(DeprecationWarning, match="amplification"):
        a_old = dc.amplification(pts, th, paper.chains())
    assert np.array_equal(dc.amplification(paper, pts, th).length, a_old.length)
    # unreachable points: NaN, not an error
    assert np.isnan(dc.amplification(paper, [[0.0, -2000.0, 0.0]]).length).all()
