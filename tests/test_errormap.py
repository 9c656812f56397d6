"""Error-map compensation (model-free) and its comparison with the calibrated model."""

from __future__ import annotations

import numpy as np
import pytest

import deltacomp as dc
from deltacomp import calibration as cal
from deltacomp import errormap as em
from conftest import random_errors, random_workspace_points

NOISE = 0.01


@pytest.fixture(scope="module")
def setup():
    """A robot with Table-2-size errors measured at 200 random poses with 0.01 mm noise."""
    nominal = dc.DeltaRobot.paper()
    rng = np.random.default_rng(7)
    true = nominal.with_errors(random_errors(rng))
    th = cal.random_poses(nominal, 200, rng)
    sim = cal.simulate_positions(true, th, noise_mm=NOISE, rng=rng)
    return nominal, true, sim.measurements


def rms(v):
    return float(np.sqrt(np.mean(v * v)))


def test_map_interpolates_measured_errors(setup):
    nominal, true, m = setup
    emap = em.build_error_map(nominal, m, kernel="thin_plate_spline", smoothing=0.0)
    np.testing.assert_allclose(emap.points_mm, nominal.forward(m.theta), atol=1e-12)
    np.testing.assert_allclose(emap.error(emap.points_mm), m.points - emap.points_mm, atol=1e-8)
    np.testing.assert_allclose(emap.predict(m.theta), m.points, atol=1e-8)


def test_map_reproduces_a_linear_error_field_exactly():
    """A linear polynomial is part of the interpolant: an affine error field is exact anywhere."""
    nominal = dc.DeltaRobot.paper()
    rng = np.random.default_rng(0)
    th = cal.random_poses(nominal, 40, rng)
    Q = nominal.forward(th)
    A = np.array([[1e-3, 2e-3, 0.0], [0.0, -1e-3, 5e-4], [3e-4, 0.0, 1e-3]])
    b = np.array([0.5, -0.2, 0.1])
    m = cal.Measurements.from_positions(th, Q + Q @ A.T + b)
    emap = em.build_error_map(nominal, m, kernel="cubic", smoothing=0.0)
    P = random_workspace_points(rng, 100)
    np.testing.assert_allclose(emap.error(P), P @ A.T + b, atol=1e-9)
    comp = emap.compensate(P, tol_mm=1e-12)
    Qc = nominal.forward(comp.theta)
    np.testing.assert_allclose(Qc + Qc @ A.T + b, P, atol=1e-9)  # the field's robot lands on P
    assert comp.converged.all() and comp.iterations.max() <= 15


@pytest.mark.parametrize("shape", [(50,), (5, 10)])
def test_compensation_reaches_targets(setup, shape):
    nominal, true, m = setup
    emap = em.build_error_map(nominal, m)
    rng = np.random.default_rng(1)
    P = random_workspace_points(rng, int(np.prod(shape))).reshape(shape + (3,))
    comp = emap.compensate(P)
    assert comp.theta.shape == shape + (3,) and comp.inside.shape == shape
    assert comp.converged.all() and comp.residual_mm.max() < 1e-8
    reached = true.forward(comp.theta)
    err_after = np.linalg.norm(reached - comp.targets, axis=-1)
    err_before = np.linalg.norm(true.forward(comp.theta_nominal) - comp.targets, axis=-1)
    inside = comp.inside
    assert inside.mean() > 0.5
    assert rms(err_after[inside]) < 0.03 and rms(err_before) > 2.0
    # the map's own prediction of the uncompensated error is close to the truth
    np.testing.assert_allclose(comp.predicted_error_mm, true.forward(comp.theta_nominal) - comp.targets,
                               atol=0.15)


def test_outside_the_measured_region_is_flagged(setup):
    nominal, _, m = setup
    emap = em.build_error_map(nominal, m, kernel="thin_plate_spline", smoothing=0.0)
    comp = emap.compensate([[0.0, -480.0, 0.0], [0.0, -330.0, 0.0]])
    assert comp.inside.tolist() == [True, False]


def test_model_beats_map_on_the_same_measurements(setup):
    """Held-out prediction (5-fold): the calibrated model is at the noise floor (sqrt(3) * 0.01
    mm for the 3-D norm), the map is a few times worse, both far below no compensation."""
    nominal, true, m = setup
    c = em.compare_with_model(nominal, m.subset(np.arange(100)))
    assert c.model_rms_mm < 0.025 < c.map_rms_mm < 0.2 < 2.0 < c.nominal_rms_mm
    assert c.map_errors_mm.shape == (100,) and np.isfinite(c.model_errors_mm).all()
    d = c.to_dict()
    assert d["folds"] == 5 and d["model_rms_mm"] == c.model_rms_mm


def test_cross_validation_picks_settings(setup):
    nominal, _, m = setup
    emap = em.build_error_map(nominal, m.subset(np.arange(60)))
    assert len(emap.cv_table) == len(em.KERNELS) * 7
    best = min(r for _, _, r in emap.cv_table)
    assert emap.cv_rms_mm == best and (emap.kernel, emap.smoothing) in {(k, s) for k, s, _ in emap.cv_table}


def test_bad_input(setup):
    nominal, _, m = setup
    d = cal.Measurements.from_distances(m.theta[:5], m.theta[5:10], np.ones(5))
    with pytest.raises(cal.MeasurementError, match="needs position rows"):
        em.build_error_map(nominal, d)
    with pytest.raises(cal.MeasurementError, match="at least 5 position rows"):
        em.build_error_map(nominal, m.subset(np.arange(3)), kernel="cubic")
    with pytest.raises(dc.ParameterError, match="kernel 'gaussian'"):
        em.build_error_map(nominal, m, kernel="gaussian")
    emap = em.build_error_map(nominal, m.subset(np.arange(30)), kernel="cubic", smoothing=0.0)
    with pytest.raises(dc.UnreachableError):
        emap.compensate([[0.0, -2000.0, 0.0]])
    with pytest.raises(cal.MeasurementError, match="needs at least 10 position rows"):
        em.compare_with_model(nominal, m.subset(np.arange(8)))


def test_comparison_excludes_rows(setup):
    nominal, _, m = setup
    sub = m.subset(np.arange(40))
    c = em.compare_with_model(nominal, sub, exclude=[0, 1, 2])
    assert c.n_rows == 37 and c.map_errors_mm.shape == (37,)


def test_predictor_callable(setup):
    nominal, _, m = setup
    emap = em.build_error_map(nominal, m.subset(np.arange(50)))
    f = emap.predictor()
    q = random_workspace_points(np.random.default_rng(2), 7)
    assert f.__name__ == "error-map"
    np.testing.assert_array_equal(f(q), emap.error(q))


def test_sigma_weights_the_map():
    """Half the rows 50 times noisier than the others (sigma_mm 0.1 against 0.002): the map that
    uses sigma_mm follows the precise rows and predicts fresh poses at least twice as well as the
    same measurements without sigma (measured: 0.015 against 0.053 mm RMS)."""
    nominal = dc.DeltaRobot.paper()
    rng = np.random.default_rng(8)
    true = nominal.with_errors(random_errors(rng))
    th = cal.random_poses(nominal, 200, rng)
    T = true.forward(th)
    sig = np.where(np.arange(200) % 2 == 0, 0.002, 0.1)
    meas = T + rng.normal(size=T.shape) * sig[:, None]
    fresh = nominal.inverse(random_workspace_points(rng, 1000) * np.array([0.8, 1.0, 0.8]))
    truth = true.forward(fresh)
    weighted = em.build_error_map(nominal, cal.Measurements.from_positions(th, meas, sig))
    plain = em.build_error_map(nominal, cal.Measurements.from_positions(th, meas))
    e_w = rms(np.linalg.norm(weighted.predict(fresh) - truth, axis=-1))
    e_p = rms(np.linalg.norm(plain.predict(fresh) - truth, axis=-1))
    assert e_w < 0.5 * e_p
    # equal sigmas change nothing: the same map as without sigma
    same = em.build_error_map(nominal, cal.Measurements.from_positions(th, meas, np.full(200, 0.05)))
    np.testing.assert_allclose(same.predict(fresh), plain.predict(fresh), atol=1e-12)
    assert same.cv_rms_mm == pytest.approx(plain.cv_rms_mm, rel=1e-12)
