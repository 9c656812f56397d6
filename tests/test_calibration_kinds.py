"""A new measurement kind is one class and a registration: a dial gauge measuring the tool's
height (its y coordinate), defined here alone, is read from its file, simulated, checked, and
calibrated from together with position rows."""

from __future__ import annotations

import numpy as np
import pytest

import deltacomp as dc
from deltacomp import calibration as cal
from conftest import random_errors, random_workspace_points

NOISE = 0.01


class HeightKind(cal.MeasurementKind):
    """A dial gauge on the base measures the tool's y coordinate (robot frame): one equation."""

    name = "height"
    plural = "heights"
    value_columns = ("y_mm",)  # after the default theta1_deg..theta3_deg
    value_array = "y"

    def predict(self, tool, frame):
        return tool[0][:, 1:2]

    def jacobian(self, tool, dtool, frame):
        return dtool[0][:, 1:2, :], None


HEIGHT = HeightKind()


@pytest.fixture
def height():
    kind = cal.register_measurement_kind(HEIGHT)
    yield kind
    del cal.MEASUREMENT_KINDS[kind.name]


@pytest.fixture(scope="module")
def nominal() -> dc.DeltaRobot:
    return dc.DeltaRobot.paper()


def test_heights_calibrate_with_positions(nominal, height):
    """8 position rows (24 equations for 16 base parameters: a weak fit on their own) and 40
    heights: the fit uses both kinds, predicts fresh tool heights to the noise, and its report
    speaks of heights."""
    rng = np.random.default_rng(21)
    true = nominal.with_errors(random_errors(rng))
    th_p, th_h = cal.random_poses(nominal, 8, rng), cal.random_poses(nominal, 40, rng)
    sim_h = cal.simulate_measurements(height, true, th_h, noise_mm=NOISE, rng=rng)
    m_h = sim_h.measurements
    assert m_h.kinds == (height,) and m_h.n_equations == 40 and m_h.n_positions == 0
    np.testing.assert_allclose(m_h.of("height").values[:, 0], true.forward(th_h)[:, 1], atol=6 * NOISE)
    assert m_h.row_labels()[0] == "heights row 1"
    meas = cal.simulate_positions(true, th_p, noise_mm=NOISE, rng=rng).measurements.combined(m_h)
    assert [k.name for k in meas.kinds] == ["position", "height"] and meas.n_equations == 24 + 40

    res = cal.calibrate(nominal, meas)
    assert res.converged and len(res.fitted) == 16
    fresh = nominal.inverse(random_workspace_points(rng, 500))
    assert np.sqrt(np.mean((res.robot.forward(fresh)[:, 1] - true.forward(fresh)[:, 1]) ** 2)) <= NOISE
    z = (res.estimate_vector() - res.base_values(true.errors)) / res.std_errors()
    assert np.all(np.abs(z) < 4.0), z
    assert res.residuals_mm["height"].shape == (40, 1) and res.position_residuals_mm.shape == (8, 3)
    assert res.before.rms_mm("height") > 0.1 > res.after.rms_mm("height")
    assert "heights RMS" in res.summary()
    report = res.to_dict()
    assert report["residuals_after"]["height_rms_mm"] < 0.03
    assert report["residuals_after"]["distance_rms_mm"] is None


def test_heights_alone_cannot_fit_the_robot(nominal, height):
    """The new kind takes part in the messages and the identifiability: a height sees dd but not
    a turn of the whole robot about its vertical axis."""
    th = cal.random_poses(nominal, 10, 0)
    m = cal.simulate_measurements("height", nominal, th, noise_mm=0.0).measurements
    with pytest.raises(cal.MeasurementError, match=r"15 parameters to fit need more than 15 equations "
                       r"\(3 per position row, 1 per distance row, 1 per probe row, 1 per height row\): at least "
                       r"6 position rows, or 16 distance rows, or 16 probe rows, or 16 height rows; got 0 "
                       r"position, 0 distance, 0 probe and 10 height rows = 10 equations"):
        cal.calibrate(nominal, m)
    idf = cal.identifiability(nominal, cal.simulate_measurements(height, nominal, cal.random_poses(nominal, 60, 1),
                                                                 noise_mm=0.0).measurements)
    assert idf.rank == 15 and "dd" in idf.base
    dep = {d.fixed: d for d in idf.dependencies}
    assert dep["dalpha_1"].direction == "dalpha_1 + dalpha_2 + dalpha_3"
    with pytest.raises(dc.ParameterError, match=r"cannot all be identified from the measured heights "
                       r"\(rank 2 of 3\): unidentifiable combination\(s\): dalpha_1 \+ dalpha_2 \+ dalpha_3"):
        cal.calibrate(nominal, cal.simulate_measurements(height, nominal, cal.random_poses(nominal, 30, 2),
                                                         noise_mm=0.0).measurements, fit="dalpha")


def test_height_outliers_are_named_and_the_jacobian_is_analytic(nominal, height):
    rng = np.random.default_rng(4)
    true = nominal.with_errors(random_errors(rng))
    th_p, th_h = cal.random_poses(nominal, 12, rng), cal.random_poses(nominal, 40, rng)
    sim = cal.simulate_measurements(height, true, th_h, noise_mm=NOISE, rng=rng, outlier_fraction=0.05,
                                    outlier_mm=(1.0, 3.0))
    assert sim.outlier_rows.size == 2
    meas = cal.simulate_positions(true, th_p, noise_mm=NOISE, rng=rng).measurements.combined(sim.measurements)
    model = cal._Model(nominal, meas, None)
    full = true.errors.as_vector()
    J = model.jacobian(full)
    Jn = np.empty_like(J)
    for k in range(full.size):
        d = np.zeros(full.size)
        d[k] = 1e-6
        Jn[:, k] = (model.residuals(full + d) - model.residuals(full - d)) / 2e-6
    np.testing.assert_allclose(J, Jn, atol=2e-6 * np.abs(J).max())
    res = cal.calibrate(nominal, meas, loss="soft_l1")
    flagged = {o.index for o in res.outliers if o.kind == "height"}
    assert set(sim.outlier_rows.tolist()) <= flagged
    assert {f"heights row {k + 1}" for k in sim.outlier_rows} <= {o.row for o in res.outliers}


def test_height_files_are_recognised_by_their_header(tmp_path, nominal, height):
    """``theta1_deg..theta3_deg,y_mm`` is a height file; a position file (which also has y_mm)
    stays a position file; bad rows are named as for the built-in kinds."""
    th = np.radians([[40.0, 40.0, 40.0], [30.0, 35.0, 40.0]])
    y = nominal.forward(th)[:, 1]
    p = tmp_path / "heights.csv"
    p.write_text("theta1_deg,theta2_deg,theta3_deg,y_mm,sigma_mm\n"
                 + "".join(f"{a:.12g},{b:.12g},{c:.12g},{v:.12g},0.005\n" for (a, b, c), v in zip(np.degrees(th), y)))
    q = tmp_path / "pos.csv"
    q.write_text("theta1_deg,theta2_deg,theta3_deg,x_mm,y_mm,z_mm\n40,40,40,0,-500,0\n")
    m = cal.read_measurements(p, q)
    assert m.n_positions == 1 and m.n_rows("height") == 2 and m.of(height).sigma.tolist() == [0.005, 0.005]
    assert m.of(height).labels[1].endswith("heights.csv: data row 2 (line 3)")
    np.testing.assert_allclose(m.of(height).theta[0], th, atol=1e-12)
    bad = tmp_path / "bad.csv"
    bad.write_text("theta1_deg,theta2_deg,theta3_deg,y_mm\n40,40,40,-500\n40,40,40,oops\n")
    with pytest.raises(cal.MeasurementError, match=r"bad.csv: data row 2 \(line 3\): y_mm='oops'"):
        cal.read_measurements(bad)
    none = tmp_path / "none.csv"
    none.write_text("a_mm\n1\n")
    with pytest.raises(cal.MeasurementError, match="none of the position columns .* and the height columns"):
        cal.read_measurements(none)
    off = cal.Measurements.from_rows(height.rows(th, values=y + np.array([0.0, 90.0])))
    with pytest.raises(cal.MeasurementError, match=r"(?s)more than 50 mm.*heights row 2: 90 mm off"):
        cal.calibrate(nominal, off)


def test_a_kind_must_be_registered_and_consistent(height):
    with pytest.raises(dc.ParameterError, match="registered already"):
        cal.register_measurement_kind(HeightKind())

    class Broken(HeightKind):
        name = "broken"
        value_columns = ()

    with pytest.raises(dc.ParameterError, match="one column per value"):
        cal.register_measurement_kind(Broken())

    class Unregistered(HeightKind):
        name = "unregistered"
        value_columns = ("h_mm",)

    rows = Unregistered().rows(np.radians([[40.0, 40.0, 40.0]]), values=[-500.0])
    with pytest.raises(cal.MeasurementError, match="'unregistered' is not registered"):
        cal.Measurements.from_rows(rows)
