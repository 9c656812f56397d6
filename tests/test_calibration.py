"""Calibration: identification Jacobian, identifiability, the issue's accuracy targets, planning,
bad input. Measurements are simulated with the exact forward kinematics of a known robot."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from scipy.spatial.transform import Rotation

import deltacomp as dc
from deltacomp import calibration as cal
from deltacomp.calibration import Measurements, _Model
from conftest import random_errors, random_workspace_points, seeds

NOISE = 0.01


@pytest.fixture(scope="module")
def nominal() -> dc.DeltaRobot:
    return dc.DeltaRobot.paper()


@pytest.fixture(scope="module")
def plan30(nominal) -> cal.PosePlan:
    return cal.plan_poses(nominal, 30)


def fresh_theta(nominal, rng, n=1000):
    """Commanded angles of ``n`` fresh random poses (nominal inverse of random workspace points)."""
    return nominal.inverse(random_workspace_points(rng, n))


def rms3(d):
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))


# --------------------------------------------------------------------------- Jacobians
def test_identification_jacobian_matches_finite_differences(nominal):
    """The analytic Jacobian of positions (with an instrument frame) and distances."""
    rng = np.random.default_rng(3)
    robot = nominal.with_errors(random_errors(rng))
    th = fresh_theta(nominal, rng, 6)
    meas = Measurements.from_positions(th, robot.forward(th)).combined(
        Measurements.from_distances(th[:3], th[3:], np.full(3, 100.0))
    )
    R0 = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix()
    model = _Model(nominal, meas, R0)
    full = np.concatenate([robot.errors.as_vector(), [5.0, -3.0, 2.0, 0.03, -0.02, 0.05]])
    J = model.jacobian(full)
    Jn = np.empty_like(J)
    for k in range(full.size):
        h = 1e-6
        d = np.zeros(full.size)
        d[k] = h
        Jn[:, k] = (model.residuals(full + d) - model.residuals(full - d)) / (2 * h)
    np.testing.assert_allclose(J, Jn, atol=2e-6 * np.abs(J).max())


# --------------------------------------------------------------------------- identifiability
def test_positions_identify_16_parameters(nominal, plan30):
    m = cal.simulate_positions(nominal, plan30.theta, noise_mm=0.0).measurements
    idf = cal.identifiability(nominal, m)
    assert idf.rank == 16 and len(idf.base) == 16
    assert sorted(idf.fixed) == sorted(f"{s}_{i}" for s in ("dr2", "Re", "rho") for i in (1, 2, 3))
    assert idf.estimates["dr1_1"] == "dr1_1 - dr2_1"
    assert idf.estimates["da_2"] == "da_2 + Re_2"
    assert idf.estimates["dc_3"] == "dc_3 + rho_3"
    dep = {d.fixed: d for d in idf.dependencies}
    assert dep["Re_2"].acts_as == "Re_2 acts as da_2"
    assert dep["dr2_1"].direction == "dr1_1 + dr2_1"
    assert np.isfinite(idf.condition_number) and idf.condition_number < 1e3
    # the gap between identifiable and not is many orders of magnitude (structural)
    sv = idf.singular_values / idf.singular_values[0]
    assert sv[15] > 1e-4 and sv[16] < 1e-12


def test_null_directions_change_no_measurement(nominal, plan30):
    """Moving the parameters along each reported direction leaves the exact model unchanged."""
    rng = np.random.default_rng(0)
    robot = nominal.with_errors(random_errors(rng))
    th = plan30.theta
    idf = cal.identifiability(robot, Measurements.from_positions(th, robot.forward(th)))
    names = dc.ErrorParams.vector_names()
    for j, d in enumerate(idf.dependencies):
        v = robot.errors.as_vector().copy()
        for name, c in d.coefficients.items():
            v[names.index(name)] += 0.05 * c
        moved = robot.with_errors(dc.ErrorParams.from_vector(v))
        assert np.abs(moved.forward(th) - robot.forward(th)).max() < 1e-9, d.direction


def test_distances_cannot_see_dd_or_a_common_rotation(nominal):
    rng = np.random.default_rng(1)
    ta, tb = fresh_theta(nominal, rng, 50), fresh_theta(nominal, rng, 50)
    m = cal.simulate_distances(nominal, ta, tb, noise_mm=0.0).measurements
    idf = cal.identifiability(nominal, m)
    assert idf.rank == 14
    dep = {d.fixed: d for d in idf.dependencies}
    assert dep["dd"].acts_as == "dd has no effect on the measured distances"
    assert dep["dalpha_1"].direction == "dalpha_1 + dalpha_2 + dalpha_3"
    assert idf.estimates["dalpha_2"] == "dalpha_2 - dalpha_1"


def test_frame_absorbs_dd_and_the_common_rotation(nominal, plan30):
    m = cal.simulate_positions(nominal, plan30.theta, noise_mm=0.0).measurements
    idf = cal.identifiability(nominal, m, frame=True)
    assert idf.rank == 20 and len(idf.names) == 31
    dep = {d.fixed: d for d in idf.dependencies}
    assert dep["dd"].direction == "dd + frame_ty"
    assert dep["dalpha_1"].direction == "dalpha_1 + dalpha_2 + dalpha_3 - frame_ry"
    assert idf.estimates["frame_ty"] == "frame_ty - dd"


# --------------------------------------------------------------------------- the targets
def test_positions_target_rms_and_honest_standard_errors(nominal, plan30):
    """Table-2-size errors in random directions, 30 planned poses, 0.01 mm noise: 1000 fresh
    poses predicted with RMS (3-D) <= 0.01 mm, true base parameters within 3 standard errors."""
    rng = np.random.default_rng(2019)
    true = nominal.with_errors(random_errors(rng))
    sim = cal.simulate_positions(true, plan30.theta, noise_mm=NOISE, rng=rng)
    res = cal.calibrate(nominal, sim.measurements)
    assert res.converged and len(res.fitted) == 16
    th = fresh_theta(nominal, rng)
    assert rms3(res.robot.forward(th) - true.forward(th)) <= NOISE
    z = (res.estimate_vector() - res.base_values(true.errors)) / res.std_errors()
    assert np.all(np.abs(z) < 3.0), z
    assert res.after.position_rms_mm < 0.03 < res.before.position_rms_mm
    assert not res.outliers  # (false-alarm probability 1e-4 per row)


def test_standard_errors_are_calibrated_over_many_fits(nominal, plan30):
    """Over 12 independent simulations the squared z-scores average about 1 (a t distribution
    with 74 degrees of freedom has variance 1.03) and about 68 % lie within one standard error."""
    z = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        true = nominal.with_errors(random_errors(rng))
        res = cal.calibrate(nominal, cal.simulate_positions(true, plan30.theta, noise_mm=NOISE, rng=rng).measurements)
        z.append((res.estimate_vector() - res.base_values(true.errors)) / res.std_errors())
    z = np.concatenate(z)
    assert 0.75 < np.mean(z**2) < 1.35
    assert 0.58 < np.mean(np.abs(z) < 1) < 0.78


def test_distances_only_predict_distances(nominal):
    """50 ball-bar pairs with 0.01 mm noise: fresh distances predicted as well as the noise; the
    positions agree with the truth only up to what distances cannot see (a rigid motion)."""
    rng = np.random.default_rng(5)
    true = nominal.with_errors(random_errors(rng))
    ta, tb = fresh_theta(nominal, rng, 50), fresh_theta(nominal, rng, 50)
    res = cal.calibrate(nominal, cal.simulate_distances(true, ta, tb, noise_mm=NOISE, rng=rng).measurements)
    assert len(res.fitted) == 14 and {"dd", "dalpha_1"} <= set(res.identifiability.fixed)
    fa, fb = fresh_theta(nominal, rng), fresh_theta(nominal, rng)
    d_pred = np.linalg.norm(res.robot.forward(fa) - res.robot.forward(fb), axis=-1)
    d_true = np.linalg.norm(true.forward(fa) - true.forward(fb), axis=-1)
    assert np.sqrt(np.mean((d_pred - d_true) ** 2)) <= NOISE
    P, T = res.robot.forward(fa), true.forward(fa)
    assert rms3(P - T) > 0.05  # dd and the common rotation are not known ...
    aligned = cal._kabsch(P, T).apply(P)
    assert rms3(aligned - T) <= NOISE  # ... but that is all that is missing
    z = (res.estimate_vector() - res.base_values(true.errors)) / res.std_errors()
    assert np.all(np.abs(z) < 3.5)


@pytest.mark.parametrize("loss", ["soft_l1", "huber"])
def test_robust_loss_meets_target_with_outliers_and_names_rows(nominal, plan30, loss):
    rng = np.random.default_rng(11)
    true = nominal.with_errors(random_errors(rng))
    sim = cal.simulate_positions(true, plan30.theta, noise_mm=NOISE, rng=rng, outlier_fraction=0.05,
                                 outlier_mm=(3.0, 8.0))
    assert sim.outlier_rows.size == 2
    res = cal.calibrate(nominal, sim.measurements, loss=loss)
    th = fresh_theta(nominal, rng)
    assert rms3(res.robot.forward(th) - true.forward(th)) <= NOISE
    found = {o.index for o in res.outliers}
    assert set(sim.outlier_rows.tolist()) <= found and len(found) <= 3
    labels = {o.row for o in res.outliers}
    assert {f"positions row {k + 1}" for k in sim.outlier_rows} <= labels
    assert all(o.residual_mm > 2.0 for o in res.outliers if o.index in sim.outlier_rows)
    lin = cal.calibrate(nominal, sim.measurements, loss="linear")
    assert rms3(lin.robot.forward(th) - true.forward(th)) > 5 * NOISE  # why the robust loss exists


def test_instrument_frame(nominal, plan30):
    """A tracker 1.5 m away and turned by 140 deg: fitted with the frame, predicted to the noise."""
    rng = np.random.default_rng(8)
    true = nominal.with_errors(random_errors(rng))
    R = Rotation.from_euler("xyz", [20, -35, 140], degrees=True).as_matrix()
    frame = cal.InstrumentFrame(np.array([1500.0, -200.0, 800.0, 0, 0, 0]), R)
    sim = cal.simulate_positions(true, plan30.theta, noise_mm=NOISE, rng=rng, frame=frame)
    with pytest.raises(dc.DeltaCompError, match="frame"):
        cal.calibrate(nominal, sim.measurements)  # positions far from the robot's frame
    res = cal.calibrate(nominal, sim.measurements, frame=True)
    assert len(res.fitted) == 20
    th = fresh_theta(nominal, rng)
    assert rms3(res.frame.apply(res.robot.forward(th)) - frame.apply(true.forward(th))) <= 1.5 * NOISE
    # the frame absorbs the common chain rotation: frame_ry estimates frame_ry + dalpha_1
    Ry = Rotation.from_rotvec([0.0, true.errors.dalpha[0], 0.0]).as_matrix()
    angle = Rotation.from_matrix((R @ Ry).T @ res.frame.rotation).magnitude()
    se = max(res.parameter(n).std_error for n in ("frame_rx", "frame_ry", "frame_rz"))
    assert angle < 3 * se and se < 1e-3


@settings(max_examples=5, deadline=None)
@given(seeds)
def test_noise_free_fit_recovers_base_parameters_exactly(seed):
    nominal = dc.DeltaRobot.paper()
    rng = np.random.default_rng(seed)
    true = nominal.with_errors(random_errors(rng))
    th = cal.random_poses(nominal, 20, rng)
    res = cal.calibrate(nominal, Measurements.from_positions(th, true.forward(th)))
    np.testing.assert_allclose(res.estimate_vector(), res.base_values(true.errors), atol=1e-8)
    th2 = fresh_theta(nominal, rng, 50)
    assert np.abs(res.robot.forward(th2) - true.forward(th2)).max() < 1e-8


def test_start_robot_errors_stay_on_fixed_parameters(nominal, plan30):
    start = nominal.with_errors(Re=0.01, rho=(0.0, 0.02, 0.0))
    true = nominal.with_errors(random_errors(np.random.default_rng(4)))
    res = cal.calibrate(start, cal.simulate_positions(true, plan30.theta, noise_mm=0.0).measurements)
    assert res.robot.errors.Re == (0.01, 0.01, 0.01) and res.robot.errors.rho == (0.0, 0.02, 0.0)
    th = fresh_theta(nominal, np.random.default_rng(1), 100)
    assert np.abs(res.robot.forward(th) - true.forward(th)).max() < 1e-8


def test_explicit_subset_and_bounds(nominal, plan30):
    true = nominal.with_errors(dtheta=(0.02, -0.01, 0.005))
    m = cal.simulate_positions(true, plan30.theta, noise_mm=0.0).measurements
    res = cal.calibrate(nominal, m, fit="dtheta")
    assert res.fitted == ["dtheta_1", "dtheta_2", "dtheta_3"]
    np.testing.assert_allclose(res.robot.errors.dtheta, (0.02, -0.01, 0.005), atol=1e-10)
    assert res.parameter("da_1").status == "fixed: not selected"
    b = cal.calibrate(nominal, m, fit="dtheta", bounds={"dtheta_1": (-0.01, 0.01)})
    assert b.parameter("dtheta_1").at_bound and b.parameter("dtheta_1").estimate == pytest.approx(0.01)
    with pytest.raises(dc.ParameterError, match="no such fitted parameter"):
        cal.calibrate(nominal, m, fit="dtheta", bounds={"da_1": (-1, 1)})


def test_report_dict_is_json(nominal, plan30):
    import json

    res = cal.calibrate(nominal, cal.simulate_positions(nominal.paper_table2(), plan30.theta, rng=1).measurements)
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d["identifiability"]["rank"] == 16
    assert len(d["parameters"]) == 25 and d["residuals_after"]["position_rms_mm"] < 0.03
    assert {u["fixed"] for u in d["identifiability"]["unidentifiable"]} >= {"Re_1", "dr2_3"}


# --------------------------------------------------------------------------- planning
def test_plan_beats_random_poses(nominal, plan30):
    p = plan30
    assert p.theta.shape == (30, 3) and len(p.fitted) == 16
    assert p.sigma_min > np.median(p.random_sigma_min)
    assert p.logdet > np.max(p.random_logdet)
    assert p.cond < np.median(p.random_cond)
    assert p.predicted_rms_mm < np.median(p.random_predicted_rms_mm)
    ws = cal.Workspace.default(nominal)
    r = np.hypot(p.points[:, 0], p.points[:, 2])
    assert np.all(r <= ws.radius_mm + 1e-9)
    assert np.all((p.points[:, 1] >= ws.y_min_mm) & (p.points[:, 1] <= ws.y_max_mm))
    np.testing.assert_allclose(nominal.forward(p.theta), p.points, atol=1e-9)
    assert len(set(map(tuple, p.theta))) == 30


def test_plan_e_criterion(nominal):
    p = cal.plan_poses(nominal, 20, criterion="E", n_candidates=600, n_random=20)
    assert p.sigma_min > np.max(p.random_sigma_min)


@pytest.mark.parametrize("length", [None, 100.0])
def test_plan_pairs_beats_random_pairs(nominal, length):
    """Ball-bar pairs: the D-optimal plan beats random pairs of the same kind on every measure;
    with a bar length each pair's nominal tool positions are exactly that far apart; both ends
    inside the workspace; the base set is what distances identify (no dd, no common rotation)."""
    p = cal.plan_pairs(nominal, 40, length_mm=length, n_candidates=1000, n_random=30, seed=2)
    assert isinstance(p, cal.PairPlan) and p.theta_a.shape == p.theta_b.shape == (40, 3)
    assert len(p.fitted) == 14 and "dd" not in p.fitted and "dalpha_1" not in p.fitted
    assert p.logdet > np.max(p.random_logdet)
    assert p.sigma_min > np.median(p.random_sigma_min)
    assert p.predicted_rms_mm < np.median(p.random_predicted_rms_mm)
    np.testing.assert_allclose(nominal.forward(p.theta_a), p.points_a, atol=1e-9)
    np.testing.assert_allclose(nominal.forward(p.theta_b), p.points_b, atol=1e-9)
    ws = cal.Workspace.default(nominal)
    assert ws.contains(p.points_a).all() and ws.contains(p.points_b).all()
    if length is not None:
        np.testing.assert_allclose(p.distance_mm, length, atol=1e-9)
    d = p.to_dict()
    assert d["n_pairs"] == 40 and d["length_mm"] == length
    assert p.summary().startswith("40 pose pairs (D-optimal over 1000 candidates) for 14 base parameters")
    assert "predicted RMS distance error" in p.summary()


def test_planned_pairs_calibrate_better_than_random_pairs(nominal):
    """The plan's promise checked by fitting: with the same noise, 40 planned 100 mm bar pairs
    predict fresh distances better than 40 random bar pairs, over 8 simulated robots (the median
    of the RMS prediction errors), and both to about the noise level."""
    plan = cal.plan_pairs(nominal, 40, length_mm=100.0, n_candidates=1000, n_random=5, seed=3)
    rng = np.random.default_rng(4)
    fa, fb = cal.random_pairs(nominal, 500, rng, length_mm=100.0)
    planned, random = [], []
    for _ in range(8):
        true = nominal.with_errors(random_errors(rng))
        d_true = np.linalg.norm(true.forward(fa) - true.forward(fb), axis=-1)
        ra, rb = cal.random_pairs(nominal, 40, rng, length_mm=100.0)
        for (ta, tb), out in (((plan.theta_a, plan.theta_b), planned), ((ra, rb), random)):
            res = cal.calibrate(nominal, cal.simulate_distances(true, ta, tb, noise_mm=NOISE, rng=rng).measurements)
            d = np.linalg.norm(res.robot.forward(fa) - res.robot.forward(fb), axis=-1)
            out.append(np.sqrt(np.mean((d - d_true) ** 2)))
    assert np.median(planned) < np.median(random)
    assert np.median(planned) <= NOISE


def test_pairs_planned_on_a_robot_with_errors_keep_the_bar_length():
    """Planned at an actual robot's errors, the pairs are still placed on the nominal robot
    (what the controller commands): their nominal tool positions are the bar length apart."""
    robot = dc.DeltaRobot.paper_table2()
    p = cal.plan_pairs(robot, 20, length_mm=150.0, n_candidates=300, n_random=3, criterion="E")
    np.testing.assert_allclose(p.distance_mm, 150.0, atol=1e-9)
    np.testing.assert_allclose(robot.nominal().forward(p.theta_a), p.points_a, atol=1e-9)
    q = cal.plan_poses(robot, 10, n_candidates=300, n_random=3)
    np.testing.assert_allclose(robot.nominal().forward(q.theta), q.points, atol=1e-9)


def test_pairs_need_a_bar_that_fits_and_enough_pairs(nominal):
    with pytest.raises(dc.ParameterError, match="too few well-conditioned pose pairs 400 mm apart"):
        cal.random_pairs(nominal, 10, 0, length_mm=400.0)
    with pytest.raises(dc.ParameterError, match="bar length: expected a positive number of mm"):
        cal.random_pairs(nominal, 10, 0, length_mm=-1.0)
    with pytest.raises(dc.ParameterError, match=r"14 base parameters need at least 15 pairs \(1 equation each\)"):
        cal.plan_pairs(nominal, 14, n_candidates=200)
    with pytest.raises(dc.ParameterError, match="400 pairs cannot be chosen from 300 candidates"):
        cal.plan_pairs(nominal, 400, n_candidates=300)
    with pytest.raises(dc.ParameterError, match="40 poses cannot be chosen from 30 candidates"):
        cal.plan_poses(nominal, 40, n_candidates=30)


def test_plan_needs_enough_poses(nominal):
    with pytest.raises(dc.ParameterError, match="at least 6 poses"):
        cal.plan_poses(nominal, 5)


# --------------------------------------------------------------------------- bad input
def test_too_few_measurements_says_how_many(nominal, plan30):
    m = cal.simulate_positions(nominal, plan30.theta[:5], noise_mm=0.0).measurements
    with pytest.raises(cal.MeasurementError, match="at least 6 position rows, or 17 distance rows"):
        cal.calibrate(nominal, m)
    with pytest.raises(cal.MeasurementError, match="3 parameters .* at least 2 position rows"):
        cal.calibrate(nominal, m.subset([0]), fit="dtheta")


def test_rank_deficient_fit_names_the_combination(nominal, plan30):
    m = cal.simulate_positions(nominal, plan30.theta, noise_mm=0.0).measurements
    with pytest.raises(dc.ParameterError, match=r"(?s)da_2 - Re_2 \(Re_2 acts as da_2\)"):
        cal.calibrate(nominal, m, fit="da,Re,dtheta")
    with pytest.raises(dc.ParameterError, match="dd has no effect on the measured distances"):
        th = plan30.theta
        cal.calibrate(nominal, cal.simulate_distances(nominal, th[:15], th[15:], noise_mm=0).measurements,
                      fit="dd,dtheta")


def test_bad_rows_are_named(nominal, plan30):
    th = plan30.theta.copy()
    pts = nominal.forward(th)
    bad = pts.copy()
    bad[3, 1] = np.nan
    bad[7, 0] = np.inf
    with pytest.raises(cal.MeasurementError, match=r"(?s)2 of 30 .*positions row 4.*positions row 8"):
        Measurements.from_positions(th, bad)
    with pytest.raises(cal.MeasurementError, match="(?s)sigma_mm <= 0.*positions row 2"):
        Measurements.from_positions(th, pts, sigma=np.r_[1.0, 0.0, np.ones(28)])
    far = pts.copy()
    far[4] = [0.0, -2000.0, 0.0]
    with pytest.raises(dc.UnreachableError, match=r"(?s)positions row 5: point \(0, -2000, 0\) mm"):
        cal.calibrate(nominal, Measurements.from_positions(th, far))
    off = th.copy()
    off[2] = np.radians([90.0, -90.0, -90.0])  # all three elbows straight up: collinear
    with pytest.raises(dc.UnreachableError, match=r"(?s)outside the robot's range.*positions row 3: theta "
                       r"\(90, -90, -90\) deg: degenerate"):
        cal.calibrate(nominal, Measurements.from_positions(off, pts))
    off[2] = np.radians([170.0, 170.0, 170.0])  # reachable, but with the elbows inward
    with pytest.raises(dc.UnreachableError, match=r"(?s)outside the nominal robot's working range.*positions row 3"):
        cal.calibrate(nominal, Measurements.from_positions(off, pts))
    wrap = th.copy()
    wrap[6, 0] += 2 * np.pi
    with pytest.raises(cal.MeasurementError, match=r"(?s)outside -180..180 deg.*positions row 7"):
        cal.calibrate(nominal, Measurements.from_positions(wrap, pts))
    moved = pts.copy()
    moved[9] += [0.0, 80.0, 0.0]
    with pytest.raises(cal.MeasurementError, match=r"(?s)more than 50 mm.*positions row 10: 80 mm off"):
        cal.calibrate(nominal, Measurements.from_positions(th, moved))


def test_shape_errors_quote_shapes():
    with pytest.raises(cal.MeasurementError, match=r"(?s)points: expected shape \(2, 3\), got \(3, 3\)"):
        Measurements.from_positions(np.zeros((2, 3)), np.zeros((3, 3)))


def test_unknown_names_and_loss(nominal, plan30):
    m = cal.simulate_positions(nominal, plan30.theta, noise_mm=0.0).measurements
    with pytest.raises(dc.ParameterError, match="unknown parameter 'db'"):
        cal.calibrate(nominal, m, fit="db")
    with pytest.raises(dc.ParameterError, match="without the instrument frame"):
        cal.calibrate(nominal, m, fit="frame_tx")
    with pytest.raises(dc.ParameterError, match="loss"):
        cal.calibrate(nominal, m, loss="cauchy-ish")


def test_read_measurements_lists_bad_rows(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("# comment\ntheta1_deg,theta2_deg,theta3_deg,x_mm,y_mm,z_mm\n"
                 "40,40,40,0,-500,0\n40,40,,0,-500,0\n40,40,40,0,nan,0\n")
    with pytest.raises(cal.MeasurementError) as exc:
        cal.read_measurements(p)
    msg = str(exc.value)
    assert "2 of 3 row(s)" in msg and "data row 2 (line 4): theta3_deg=''" in msg
    assert "data row 3 (line 5): y_mm='nan'" in msg
    q = tmp_path / "d.csv"
    q.write_text("thetaA1_deg,thetaA2_deg,thetaA3_deg,thetaB1_deg,thetaB2_deg,thetaB3_deg,distance_mm,sigma_mm\n"
                 "40,40,40,30,30,30,100,0.01\n")
    m = cal.read_measurements(p.with_name("none.csv")) if False else cal.read_measurements(q)
    assert m.n_distances == 1 and m.distance_sigma[0] == 0.01
    assert m.distance_labels[0].endswith("data row 1 (line 2)")
    r = tmp_path / "x.csv"
    r.write_text("a_mm,b_mm\n1,2\n")
    with pytest.raises(cal.MeasurementError, match="none of the position columns"):
        cal.read_measurements(r)


def test_many_rows_never_ask_for_a_square_matrix_of_the_rows(nominal, monkeypatch):
    """The blind-direction analysis of a fit took ``svd(A, full_matrices=True)`` of the rows:
    26.8 GiB for 20,000 positions (a MemoryError). No SVD of the fit asks for the (rows x rows)
    factor any more."""
    rng = np.random.default_rng(5)
    true = nominal.with_errors(random_errors(rng))
    sim = cal.simulate_positions(true, nominal.inverse(random_workspace_points(rng, 1500)),
                                 noise_mm=NOISE, rng=rng)
    real = np.linalg.svd
    square = []

    def svd(a, full_matrices=True, compute_uv=True, **kw):
        if full_matrices and compute_uv and a.ndim == 2 and a.shape[0] > max(a.shape[1], 100):
            square.append(a.shape)
        kw["compute_uv"] = compute_uv
        return real(a, full_matrices=full_matrices, **kw)

    monkeypatch.setattr(np.linalg, "svd", svd)
    res = cal.calibrate(nominal, sim.measurements)
    assert res.converged and res.after.position_rms_mm < 0.03
    assert square == []
