"""Singular poses inside the workspace (issue 16): the forward never returns a wrong pose, and
near-singular poses are named with their error amplification.

The paper's robot has r1 = r2, so every chain whose arm is vertical has its sphere centre at
(0, -a, 0); where two arms are vertical at once two spheres coincide: a parallel (type-II)
singularity on (part of) the sphere |p - (0, -a, 0)| = c, which crosses the working volume.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given

import deltacomp as dc
from deltacomp import kinematics as kin
from deltacomp.cli import main

from conftest import seeds

BACKENDS = ("numpy", None)  # None: the compiled kernels (numba)
CENTRE = np.array([0.0, -200.0, 0.0])  # (0, -a, 0) of the paper's robot


def shell_points(rng: np.random.Generator, n: int, inside_mm: float) -> np.ndarray:
    """``n`` points ``inside_mm`` inside the singular sphere of the paper's robot, below its
    centre (the half that crosses the working volume)."""
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v[:, 1] = -np.abs(v[:, 1])
    return CENTRE + v * (400.0 - inside_mm)


def ld_solution(P: np.ndarray, theta: np.ndarray, chains) -> np.ndarray:
    """The exact forward solution nearest ``P``, refined by Newton's method on the loop
    closure in long double (an implementation independent of the closed form)."""
    L = np.longdouble
    th = theta.astype(L) + np.asarray(chains.dtheta, dtype=L)
    a, c = np.asarray(chains.a, dtype=L), np.asarray(chains.c, dtype=L)
    xl = np.asarray(chains.r1, dtype=L) - np.asarray(chains.r2, dtype=L) + a * np.cos(th)
    yl = -a * np.sin(th) - np.asarray(chains.D, dtype=L)
    al = np.asarray(chains.alpha, dtype=L)
    S = np.stack([xl * np.cos(al), yl, -xl * np.sin(al)], axis=-1)  # (n, 3, 3)
    T = P.astype(L)
    for _ in range(6):
        u = T[:, None, :] - S
        f = np.einsum("nik,nik->ni", u, u) - c * c
        J = 2.0 * u
        # solve J dT = f (3 x 3, Cramer in long double: numpy's solve has no long double)
        det = np.einsum("nk,nk->n", J[:, 0], np.cross(J[:, 1], J[:, 2]))
        cols = [np.cross(J[:, 1], J[:, 2]), np.cross(J[:, 2], J[:, 0]), np.cross(J[:, 0], J[:, 1])]
        dT = sum(cols[i] * f[:, i, None] for i in range(3)) / det[:, None]
        T = T - dT
    return T.astype(np.float64)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("inside_mm", [1e-5, 1e-6])
@pytest.mark.parametrize("name", ["paper", "paper-table2"])
def test_shells_never_return_a_wrong_pose(backend, inside_mm, name):
    """The issue's shells: before, 2,826 (1e-5 mm) and 22,304 (1e-6 mm) of 2e5 points came
    back more than 1 mm wrong (worst 576 mm) and were called reachable. Now every accepted
    pose is within its stated bound of the exact solution, and the rest are named as near a
    parallel singularity (reason 4) with a bound above the forward tolerance."""
    robot = dc.load_robot(name)
    P = shell_points(np.random.default_rng(16), 20_000, inside_mm)
    with kin.use_backend(backend):
        theta = robot.inverse(P)  # every point is reachable
        fw = robot.solve_forward(theta)
    acc = fw.reachable
    assert np.isin(fw.reason[~acc], [2, 4]).all()
    r4 = fw.reason == 4
    assert (fw.bound[r4] > kin.FORWARD_RTOL * robot.c).all()
    err = np.linalg.norm(fw.points[acc] - P[acc], axis=-1)
    assert (err <= fw.bound[acc]).all() and err.max() < 1e-6
    if name == "paper":  # two spheres nearly coincide: about half the shell is beyond 1e-9 c
        assert 0.3 < r4.mean() < 0.7
        with kin.use_backend(backend), pytest.raises(dc.UnreachableError, match="error bound"):
            robot.forward(theta[r4][:1])
    else:  # Table 2's errors part the spheres: the refined closed form vouches for all
        assert acc.mean() > 0.99


@pytest.mark.parametrize("backend", BACKENDS)
def test_both_backends_agree_near_the_sphere(backend):
    robot = dc.DeltaRobot.paper_table2()
    P = shell_points(np.random.default_rng(3), 5000, 1e-5)
    with kin.use_backend("numpy"):
        th = robot.inverse(P)
        ref = robot.solve_forward(th)
    with kin.use_backend(backend):
        got = robot.solve_forward(th)
    # each backend checks its own rounding: they may differ in what they can vouch for, on a
    # few points of a shell this close (measured: 41 of 5000), never in an accepted pose
    differ = ref.reason != got.reason
    assert differ.mean() < 0.05 and np.isin(ref.reason[differ], [0, 4]).all()
    both = ref.reachable & got.reachable
    assert (np.linalg.norm(ref.points[both] - got.points[both], axis=-1)
            <= ref.bound[both] + got.bound[both]).all()


def _paper_family(rng: np.random.Generator) -> dc.DeltaRobot:
    """A random robot with r1 = r2 and equal arms (the paper's family: coincident sphere
    centres when two arms are vertical), with small errors."""
    r = rng.uniform(80, 300)
    e = 10.0 ** rng.uniform(-9, -3)
    errs = dc.ErrorParams(**{k: tuple(rng.uniform(-e, e, 3)) for k in ("dr1", "dr2", "da", "dc", "dtheta")})
    return dc.DeltaRobot(r1=r, r2=r, a=rng.uniform(100, 400), c=rng.uniform(250, 900),
                         d=rng.uniform(0, 150)).with_errors(errs)


@given(seeds)
def test_accepted_forward_solutions_satisfy_the_loop_closure(seed):
    """Random robots, angles drawn densely near the coincident-centre singularity (two arms
    within 1e-9..1e-2 rad of vertical) and at random: every accepted solution closes the
    loop to its stated bound, and lies within it of the long-double Newton solution."""
    rng = np.random.default_rng(seed)
    robot = _paper_family(rng) if rng.random() < 0.7 else dc.DeltaRobot.paper().with_errors(
        dc.ErrorParams(**{k: tuple(rng.uniform(-0.2, 0.2, 3)) for k in ("dr1", "da", "dc", "dtheta")}))
    n = 400
    th = rng.uniform(-0.3, 1.4, (n, 3))
    pair = rng.integers(0, 3, n)
    near = np.pi / 2 + rng.choice([-1, 1], (n, 2)) * 10.0 ** rng.uniform(-9, -2, (n, 2))
    th[np.arange(n), pair] = near[:, 0]
    th[np.arange(n), (pair + 1) % 3] = near[:, 1]
    th[: n // 4] = rng.uniform(-0.3, 1.4, (n // 4, 3))  # and some anywhere
    ch = robot.chains()
    for backend in BACKENDS:
        with kin.use_backend(backend):
            fw = robot.solve_forward(th)
        acc = fw.reachable
        if not acc.any():
            continue
        P = fw.points[acc]
        S = kin.elbow_centres(th[acc], ch)
        closure = np.abs(np.linalg.norm(P[:, None, :] - S, axis=-1) - np.asarray(robot.chains().c))
        assert (closure.max(axis=-1) <= fw.bound[acc]).all()
        exact = ld_solution(P, th[acc], ch)
        assert (np.linalg.norm(P - exact, axis=-1) <= fw.bound[acc] + 1e-12).all()


def _run(*argv) -> int:
    try:
        return main([str(a) for a in argv])
    except SystemExit as e:  # argparse
        return int(e.code)


@pytest.mark.parametrize("model", ["exact", "linear"])
def test_flip_point_is_named_not_766_mm(tmp_path, capsys, model):
    """The issue's point (-45, -500, -260): exact err 766.9 mm where a point 20 mm away gives
    2.4 mm. It is refused as near singular with its amplification; --allow-singular writes it
    with the columns amplification_mm_per_mm and singular."""
    inp = tmp_path / "flip.csv"
    inp.write_text("x_mm,y_mm,z_mm\n-45,-500,-260\n0,-500,0\n")
    out = tmp_path / "e.csv"
    assert _run("errors", "--in", inp, "--model", model, "--out", out) == 1
    err = capsys.readouterr().err
    assert "data row 1 (line 2)" in err and "amplification" in err and "row 2" not in err
    assert not out.exists()
    assert _run("errors", "--in", inp, "--model", model, "--out", out, "--allow-singular") == 0
    rows = np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding="utf-8")
    assert rows["singular"].tolist() == [True, False]
    assert rows["amplification_mm_per_mm"][0] > 100 and rows["amplification_mm_per_mm"][1] < 3
    # a looser threshold lets it through
    assert _run("errors", "--in", inp, "--model", model, "--out", out, "--max-amplification", "1e4") == 0


@pytest.mark.parametrize("cmd", [["ik"], ["compensate", "--predictor", "exact"],
                                 ["sensitivity", "--model", "linear"]])
def test_flip_point_in_other_commands(tmp_path, capsys, cmd):
    inp = tmp_path / "flip.csv"
    inp.write_text("x_mm,y_mm,z_mm\n-45,-500,-260\n0,-500,0\n")
    out = tmp_path / "o.csv"
    rc = _run(*cmd, "--in", inp, "--out", out)
    err = capsys.readouterr().err
    assert "near a parallel" in err and "data row 1 (line 2)" in err
    if cmd == ["ik"]:  # the inverse is well defined there: written, and named on stderr
        assert rc == 0 and out.exists()
    else:
        assert rc == 1 and not out.exists()
    assert _run(*cmd, "--in", inp, "--out", out, "--max-amplification", "0.5") == 1
    assert "--max-amplification" in capsys.readouterr().err


def test_grid_errors_above_10x_median_are_flagged():
    """The README's workspace grid (y -560..-400, x, z +-400 mm), here at 10 mm (the 5 mm grid
    of the issue: 4,043 errors above 10x the median, all flagged at the default threshold;
    the largest unflagged 36.2 mm, benchmarks/singular.py): with paper-table2 no exact or linear error above 10x the
    grid's median passes without a near-singular flag. Before, 1.2-1.3 % of the points had
    exact |dP| > 50 mm, up to 790 mm, in the shell 397.6-408.9 mm from (0, -200, 0)."""
    ax = np.arange(-400.0, 400.1, 10.0)
    G = np.stack(np.meshgrid(ax, np.arange(-560.0, -399.9, 10.0), ax, indexing="ij"), -1).reshape(-1, 3)
    nom, act = dc.DeltaRobot.paper(), dc.DeltaRobot.paper_table2()
    with kin.use_backend("numpy"):
        th, ok = nom.inverse(G, unreachable="mask")
        P, th = G[ok], th[ok]
        amp = dc.amplification(nom, P, th).length
        fw = act.solve_forward(th)
        amp_act = np.full(len(P), np.inf)  # refused by the forward: near singular
        amp_act[fw.reachable] = kin.pose_amplification(fw.points[fw.reachable], th[fw.reachable],
                                                  act.chains()).length
        flag = np.fmax(amp, amp_act) > kin.DEFAULT_MAX_AMPLIFICATION
        exact = np.linalg.norm(fw.points - P, axis=-1)
        lin_ok = amp < 1e9
        linear = np.full(len(P), np.nan)
        linear[lin_ok] = np.linalg.norm(dc.position_error(act, P[lin_ok], "linear"), axis=-1)
    dist = np.linalg.norm(P - CENTRE, axis=-1)
    for e in (exact, linear):
        big = e > 10 * np.nanmedian(e)
        assert big.sum() > 10 and not (big & ~flag).any()
    # the flagged points are the shell around the singular sphere, a few % of the grid
    assert 0.01 < flag.mean() < 0.1
    assert np.all(np.abs(dist[exact > 50] - 400) < 15)


def test_calibration_names_near_singular_measured_poses_and_never_plans_one(tmp_path, capsys):
    """Planned poses stay below the default amplification; a measured pose near the singular
    sphere (2 % inside the flip point) is named on stderr and counted in the report."""
    poses = tmp_path / "poses.csv"
    assert _run("calibrate", "plan", "--n", "30", "--out", poses) == 0
    th = np.radians(np.genfromtxt(poses, delimiter=",", names=True)[["theta1_deg", "theta2_deg",
                                                                     "theta3_deg"]].tolist())
    paper = dc.DeltaRobot.paper()
    amp = dc.amplification(paper, paper.forward(th), th).length
    assert amp.max() <= kin.DEFAULT_MAX_AMPLIFICATION
    text = poses.read_text().splitlines()
    near = [-45.0 * 0.98, -500.0, -260.0 * 0.98]  # amplification 22 (paper), 30 (paper-table2)
    flip = np.degrees(paper.inverse(near))
    text.append("31," + ",".join(repr(float(v)) for v in [*flip, *near]))
    poses.write_text("\n".join(text) + "\n")
    meas, out, rep = tmp_path / "meas.csv", tmp_path / "cal.toml", tmp_path / "rep.json"
    assert _run("simulate-measurements", "--robot", "paper-table2", "--poses", poses, "--noise-mm",
                "0.01", "--out", meas) == 0
    capsys.readouterr()
    assert _run("calibrate", "--in", meas, "--out", out, "--report", rep) == 0
    assert "position row 31" in capsys.readouterr().err
    import json

    ns = json.loads(rep.read_text())["near_singular"]
    assert ns["count"] == 1 and ns["first"][0]["amplification_mm_per_mm"] > 15


@pytest.mark.parametrize("backend", BACKENDS)
def test_one_pose_that_needs_the_refinement(backend):
    """A single pose (0-d reason arrays) through the Newton refinement (review: the NumPy path
    raised 'Calling nonzero on 0d arrays'); the same answer as in a batch."""
    robot = dc.load_robot("paper-table2")
    t = np.array([0.16055384, 1.54938221, 1.55031439])
    with kin.use_backend(backend):
        one = robot.solve_forward(t)
        many = robot.solve_forward(np.stack([t, t]))
    assert int(one.reason) == 0 and np.allclose(one.points, many.points[0], atol=1e-9)
    assert float(one.bound) <= kin.FORWARD_RTOL * robot.c


def test_plot_does_not_change_what_errors_writes(tmp_path):
    P = shell_points(np.random.default_rng(5), 6, 1e-6)
    inp = tmp_path / "p.csv"
    inp.write_text("x_mm,y_mm,z_mm\n" + "\n".join(",".join(repr(float(v)) for v in p) for p in P) + "\n")
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    args = ["errors", "--robot", "paper", "--in", inp, "--model", "linear", "--allow-singular"]
    assert _run(*args, "--out", a) == 0
    assert _run(*args, "--out", b, "--plot", tmp_path / "f.png") == 0
    assert a.read_bytes() == b.read_bytes()
