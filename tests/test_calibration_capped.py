"""The automatic parameter choice capped at what the rows allow, and the level-bed option.

Klipper's DELTA_CALIBRATE probes 7 points (the centre and 6 around it): before, the automatic
choice of a linear Delta (its trimmed base set and the bed's height and two tilts) was refused on
them as too few rows. Now the fit keeps the parameters the rows see best, leaving one degree of
freedom, and says which it left out; ``ProbeSetup(level=True)`` (``--level-bed``) holds the bed's
tilts at 0 and fits what Klipper fits (3 endstops (as two differences and the bed height), two
tower angles and the delta radius)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import deltacomp as dc
from deltacomp import calibration as cal
from deltacomp.backends import backend
from deltacomp.printer import bed_grid, format_probe_output, parse_probe_text, run_printer_job, simulate_probe_triggers
from cli_helpers import run

ERRORS = dict(dendstop=(0.9, -0.6, 0.3), dradius=(0.4, -0.3, 0.2),
              dangle=tuple(np.radians([0.25, -0.3, 0.1]).tolist()), darm=(0.1, -0.2, 0.15),
              tilt_radial=tuple(np.radians([0.1, -0.1, 0.05]).tolist()))
#: Klipper's DELTA_CALIBRATE pattern: the centre and 6 points at 90 + 60 i deg (printer frame, mm).
_ANG = np.radians(90.0 + 60.0 * np.arange(6))
XY7 = np.vstack([[0.0, 0.0], 85.0 * np.column_stack([np.cos(_ANG), np.sin(_ANG)])])
BED = ("surface_bed_height", "surface_bed_tilt_x", "surface_bed_tilt_z")
#: What the default fits on the 29 points of the shipped example (pinned before this change).
EXAMPLE_DEFAULT = ["dradius_2", "dangle_1", "dangle_2", "dendstop_1", "dendstop_2", "tilt_tangential_2",
                   *BED]


CAPPED_STATUS = "fixed: not fitted for want of rows"
HELD_STATUS = "fixed: held at its start value (a level surface)"


def printer():
    return dc.load_robot("printer")


def klipper7_text(seed: int = 0) -> str:
    F = printer()
    with backend("numpy"):
        q = simulate_probe_triggers(F.with_errors(**ERRORS), F, XY7, noise_mm=0.01, rng=seed)
    return "DELTA_CALIBRATE\n" + format_probe_output(q, "klipper")


def klipper7(seed: int = 0):
    return parse_probe_text(klipper7_text(seed), "klipper", "k7.log")


def probe_rows(xz, *, level: bool = False, seed: int = 0) -> cal.Measurements:
    """Probe rows of the erroneous printer on a level bed at z = 0 (internal x, z = X, -Y)."""
    F = printer()
    setup = cal.ProbeSetup.of(level=level) if level else None
    return cal.simulate_probe(F.with_errors(**ERRORS), np.asarray(xz, float), planes={"bed": (0.0, 0.0, 0.0)},
                              noise_mm=0.01, rng=seed, setup=setup).measurements


def true_height_rms(model) -> float:
    """RMS of the actual nozzle's height over the level bed where ``model`` commands z = 0."""
    from deltacomp.calibration._family import without_limits

    A, m = without_limits(printer().with_errors(**ERRORS)), without_limits(model)
    xy = bed_grid(90.0)
    s = m.inverse(m.to_paper(np.column_stack([xy, np.zeros(len(xy))])))
    return float(np.sqrt(np.mean(A.to_machine(A.forward(s))[:, 2] ** 2)))


# ---------------------------------------------------------------------------- capped
def test_klipper_7_points_are_fitted_and_the_capped_parameters_named():
    with backend("numpy"):
        res = run_printer_job(klipper7(), printer(), "klipper")
    c = res.calibration
    # 7 rows: 6 parameters (one degree of freedom), the bed plane among them
    assert len(c.fitted) == 6 and c.dof == 1 and set(BED) <= set(c.fitted)
    assert c.capped and not set(c.capped) & set(c.fitted)
    for n in c.capped:
        p = c.parameter(n)
        assert p.status == CAPPED_STATUS and math.isnan(p.std_error) and p.estimate == p.start
    note = f"7 rows: fitted 6 of the {6 + len(c.capped)} parameters more rows would fit; not fitted for want of rows: " \
        + ", ".join(c.capped)
    assert c.capped_note == note and note in c.summary()
    d = c.to_dict()
    assert d["capped"] == list(c.capped) and d["capped_note"] == note
    assert note in " ".join(line.strip() for line in res.summary_lines())  # the job's report says it
    # and it calibrates: the true height error falls (measured 0.30 -> 0.023 mm; asked: 5 times)
    assert true_height_rms(res.model) < true_height_rms(printer()) / 5


def test_capped_parameters_are_the_least_visible():
    """The capped choice keeps the bed plane and, of the robot's parameters, those the rows see
    most: dropping them one by one (more degrees of freedom) drops in the order of visibility."""
    meas = probe_rows(XY7 * [1, -1])
    start = printer()
    r1 = cal.calibrate(start, meas)
    r2 = cal.calibrate(start, meas, capped_dof=2)
    r3 = cal.calibrate(start, meas, capped_dof=3)
    assert (len(r1.fitted), len(r2.fitted), len(r3.fitted)) == (6, 5, 4)
    for r in (r1, r2, r3):
        assert set(BED) <= set(r.fitted)
    assert set(r3.fitted) < set(r2.fitted) < set(r1.fitted)  # nested: the least seen go first
    assert set(r1.capped) < set(r2.capped) < set(r3.capped)
    with pytest.raises(dc.ParameterError, match="capped_dof: expected a whole number >= 1, got 0"):
        cal.calibrate(start, meas, capped_dof=0)


def test_explicit_too_long_fit_is_still_refused_with_the_same_message():
    meas = probe_rows(XY7 * [1, -1])
    start = printer()
    assert len(cal.calibrate(start, meas).fitted) == 6  # the automatic choice fits these rows
    # an explicit list: 9 + the bed's 3 = 12 parameters, refused as it always was
    msg = ("12 parameters to fit need more than 12 equations (3 per position row, 1 per distance row, "
           "1 per probe row): at least 5 position rows, or 13 distance rows, or 13 probe rows; got 0 "
           "position, 0 distance and 7 probe rows = 7 equations")
    with pytest.raises(cal.MeasurementError) as exc:
        cal.calibrate(start, meas, fit="dradius,dangle,dendstop")
    assert str(exc.value) == msg


def test_default_on_plenty_of_rows_is_unchanged():
    from importlib import resources

    text = resources.files("deltacomp").joinpath("data", "examples", "printer_probe_klipper.txt").read_text()
    with backend("numpy"):
        res = run_printer_job(parse_probe_text(text, "klipper", "ex.txt"), printer(), "klipper")
    assert res.calibration.fitted == EXAMPLE_DEFAULT
    assert res.calibration.capped == () and res.calibration.capped_note == ""
    assert "for want of rows" not in "\n".join(res.summary_lines())


def test_too_few_rows_even_for_the_capped_choice_is_refused_in_one_line():
    # 4 rows: 3 parameters at most, not the bed plane and one of the robot's
    meas = probe_rows(XY7[:4] * [1, -1])
    with pytest.raises(cal.MeasurementError) as exc:
        cal.calibrate(printer(), meas)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("4 equations fit at most 3 parameters (leaving 1 degree(s) of freedom)")
    assert "surface_bed_height, surface_bed_tilt_x, surface_bed_tilt_z, one of the robot" in msg


def test_too_few_position_rows_are_refused_not_capped():
    """Capping is for kinds that ask for it (a probe); a capped fit of 3 position rows of
    paper-table2 was measured worse than no calibration (2.5-6.2 mm RMS model error against the
    nominal robot's 4.3 mm), so positions and distances keep the one-line refusal."""
    robot = dc.DeltaRobot.paper()
    th = cal.random_poses(robot, 3, np.random.default_rng(0))
    meas = cal.simulate_positions(dc.load_robot("paper-table2"), th, noise_mm=0.001, rng=1).measurements
    with pytest.raises(cal.MeasurementError, match="need more than"):
        cal.calibrate(robot, meas)  # 9 equations for 16 parameters
    assert not cal.kinds.POSITION.capped_fit and cal.kinds.PROBE.capped_fit

# ---------------------------------------------------------------------------- level bed
def test_level_bed_holds_the_tilts_and_fits_what_klipper_fits():
    with backend("numpy"):
        tilted = run_printer_job(klipper7(), printer(), "klipper")
        res = run_printer_job(klipper7(), printer(), "klipper", level_bed=True)
    c = res.calibration
    for n in BED[1:]:
        p = c.parameter(n)
        assert p.status == HELD_STATUS and p.estimate == 0.0 and math.isnan(p.std_error)
        assert n not in c.fitted and n not in c.identifiability.names  # held, not estimated
    robot = [n for n in c.fitted if not n.startswith("surface_")]
    # Klipper's 6: 3 endstops (two differences + the bed height: a common endstop error is the
    # bed height), two tower angles, the delta radius (one of the three towers': their
    # differences are not seen)
    assert sorted(n.rstrip("_123") for n in robot) == ["dangle", "dangle", "dendstop", "dendstop", "dradius"]
    assert "surface_bed_height" in c.fitted and c.dof == 1
    assert res.bed.slope_x == 0.0 and res.bed.slope_y == 0.0 and res.to_dict()["bed"]["assumed_level"]
    assert "held at their start values (a level surface): surface_bed_tilt_x, surface_bed_tilt_z" in c.summary()
    # on a level bed the assumption pays (measured 0.019 against 0.023 mm)
    assert true_height_rms(res.model) < true_height_rms(tilted.model)


def test_level_setup_in_identifiability_and_calibrate():
    meas = probe_rows(bed_grid(80.0, 20.0) * [1, -1], level=True)
    idf = cal.identifiability(printer(), meas, rtol=3e-3)
    assert "surface_bed_height" in idf.names and not set(BED[1:]) & set(idf.names)
    res = cal.calibrate(printer(), meas, fit="dradius_1,dendstop_1,dendstop_2")
    # an explicit list gets the bed's height, not its held tilts
    assert res.fitted == ["dradius_1", "dendstop_1", "dendstop_2", "surface_bed_height"]
    assert res.parameter("surface_bed_tilt_x").status == HELD_STATUS
    with pytest.raises(dc.ParameterError, match="level: expected True or False"):
        cal.ProbeSetup.of(level="yes")


# ---------------------------------------------------------------------------- the commands
def test_printer_command_prints_the_capped_line(tmp_path, capsys):
    probe = tmp_path / "k7.log"
    probe.write_text(klipper7_text())
    out = tmp_path / "job"
    assert run("printer", "--probe", probe, "--firmware", "klipper", "--robot", "printer", "--out-dir", out) == 0
    stdout = capsys.readouterr().out
    rep = json.loads((out / "calibration.json").read_text())
    note = rep["calibration"]["capped_note"]
    assert note.startswith("7 rows: fitted 6 of ") and rep["calibration"]["capped"]
    assert note in stdout.replace("\n  ", " ")
    level = tmp_path / "level"
    assert run("printer", "--probe", probe, "--firmware", "klipper", "--robot", "printer", "--level-bed",
               "--out-dir", level) == 0
    stdout = capsys.readouterr().out
    assert "assumed level (--level-bed" in stdout
    rep = json.loads((level / "calibration.json").read_text())
    assert rep["bed"]["assumed_level"] is True
    status = {p["name"]: p["status"] for p in rep["calibration"]["parameters"]}
    assert status["surface_bed_tilt_x"] == status["surface_bed_tilt_z"] == HELD_STATUS


def test_calibrate_fit_command_prints_the_capped_line(tmp_path, capsys):
    meas = probe_rows(XY7 * [1, -1])
    b = meas.of("probe")
    F = printer()
    from deltacomp.calibration._family import to_file

    cols = ["carriage1_mm", "carriage2_mm", "carriage3_mm"]
    vals = to_file(b.theta[0], F.family)
    csv = tmp_path / "probe7.csv"
    csv.write_text(",".join(cols) + "\n" + "\n".join(",".join(f"{v:.9f}" for v in r) for r in vals) + "\n")
    assert run("calibrate", "fit", "--robot", "printer", "--in", csv, "--out", tmp_path / "c.toml",
               "--report", tmp_path / "r.json") == 0
    err = capsys.readouterr().err
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["capped_note"].startswith("7 rows: fitted 6 of ") and rep["capped_note"] in err
    assert run("calibrate", "fit", "--robot", "printer", "--in", csv, "--out", tmp_path / "l.toml",
               "--report", tmp_path / "l.json", "--level-bed") == 0
    err = capsys.readouterr().err
    rep = json.loads((tmp_path / "l.json").read_text())
    assert rep["probe"]["level_bed"] is True
    assert "held at their start values (a level surface): surface_bed_tilt_x, surface_bed_tilt_z" in err
    # an explicit list that is too long: the same one-line refusal, nothing written
    out = tmp_path / "x.toml"
    assert run("calibrate", "fit", "--robot", "printer", "--in", csv, "--out", out,
               "--fit", "dradius,dangle,dendstop") == 1
    line = capsys.readouterr().err.strip()
    assert "\n" not in line and "12 parameters to fit need more than 12 equations" in line and str(csv) in line
    assert not out.exists()


def test_level_bed_needs_probe_rows(tmp_path, capsys):
    th = cal.random_poses(dc.DeltaRobot.paper(), 30, np.random.default_rng(0))
    meas = cal.simulate_positions(dc.load_robot("paper-table2"), th, noise_mm=0.001, rng=1).measurements
    b = meas.of("position")
    csv = tmp_path / "pos.csv"
    cols = ["theta1_deg", "theta2_deg", "theta3_deg", "x_mm", "y_mm", "z_mm"]
    rows = np.column_stack([np.degrees(b.theta[0]), b.measured])
    csv.write_text(",".join(cols) + "\n" + "\n".join(",".join(f"{v:.9f}" for v in r) for r in rows) + "\n")
    out = tmp_path / "c.toml"
    assert run("calibrate", "--in", csv, "--out", out, "--level-bed") == 1
    line = capsys.readouterr().err.strip()
    assert "--level-bed" in line and "probe rows" in line and "\n" not in line and not out.exists()


def test_a_capped_report_says_what_these_rows_leave_undetermined():
    """Directions the few triggers leave open are not called what a probe can never see."""
    with backend("numpy"):
        res = run_printer_job(klipper7(), printer(), "klipper")
    text = "\n".join(res.identifiability_lines())
    assert res.calibration.capped
    assert "not determined by these 7 triggers" in text and "cannot identify at all" not in text
    assert "not determined by these rows" in res.calibration.summary()
