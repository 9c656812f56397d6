"""CLI: calibrate, calibrate plan, simulate-measurements; the loop plan -> measure -> calibrate,
and bad input (non-zero exit, the row named, nothing written)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import deltacomp as dc
from deltacomp import calibration as cal
from conftest import random_workspace_points
from cli_helpers import read, run


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """plan (30 poses) -> simulated tracker measurements of paper-table2 -> calibrated robot."""
    d = tmp_path_factory.mktemp("cal")
    assert run("calibrate", "plan", "--n", 30, "--out", d / "poses.csv", "--report", d / "plan.json") == 0
    assert run("simulate-measurements", "--robot", "paper-table2", "--poses", d / "poses.csv",
               "--noise-mm", 0.01, "--seed", 3, "--out", d / "meas.csv") == 0
    assert run("calibrate", "--in", d / "meas.csv", "--out", d / "cal.toml", "--report", d / "rep.json",
               "--plot", d / "res.png") == 0
    return d


def test_plan_file_and_report(files):
    head, rows = read(files / "poses.csv")
    assert head == ["pose", "theta1_deg", "theta2_deg", "theta3_deg", "x_nominal_mm", "y_nominal_mm", "z_nominal_mm"]
    assert len(rows) == 30
    plan = json.loads((files / "plan.json").read_text())
    assert plan["planned"]["condition_number"] < plan["random"]["condition_number"]["median"]
    assert plan["planned"]["sigma_min"] > plan["random"]["sigma_min"]["median"]
    text = (files / "poses.csv").read_text()
    assert text.startswith("pose,theta1_deg,")  # the header is the first line


def test_loop_closes(files):
    """The calibrated robot file predicts the actual robot (paper-table2) to the noise level."""
    robot = dc.DeltaRobot.from_toml(files / "cal.toml")
    true = dc.DeltaRobot.paper_table2()
    th = dc.DeltaRobot.paper().inverse(random_workspace_points(np.random.default_rng(0), 1000))
    err = robot.forward(th) - true.forward(th)
    assert np.sqrt(np.mean(np.sum(err**2, -1))) <= 0.01
    # the fitted base parameters sit where the truth's equivalents are: dr1 - dr2 = 0,
    # da + Re = 0.04, dtheta = 0.02 (within 4 standard errors)
    rep = json.loads((files / "rep.json").read_text())
    p = {q["name"]: q for q in rep["parameters"]}
    for name, want in (("dr1_2", 0.0), ("da_1", 0.04), ("dtheta_3", 0.02), ("dalpha_2", 0.02)):
        assert abs(p[name]["estimate"] - want) < 4 * p[name]["std_error"], name
    assert p["Re_1"]["status"].startswith("fixed: not identifiable") and p["Re_1"]["std_error"] is None
    assert p["da_1"]["estimates"] == "da_1 + Re_1"
    idf = rep["identifiability"]
    assert idf["rank"] == 16 and idf["condition_number"] > 1
    assert {u["direction"] for u in idf["unidentifiable"]} >= {"dr1_1 + dr2_1", "da_3 - Re_3"}
    assert rep["residuals_before"]["position_rms_mm"] > 1 > 0.03 > rep["residuals_after"]["position_rms_mm"]
    assert (files / "res.png").stat().st_size > 0 and (files / "res.svg").exists()


def test_fit_subcommand_and_options(files, tmp_path, capsys):
    out = tmp_path / "c.toml"
    assert run("calibrate", "fit", "--in", files / "meas.csv", "--out", out, "--fit", "dtheta,da",
               "--bound", "dtheta_deg=-2:2", "--loss", "huber") == 0
    robot = dc.DeltaRobot.from_toml(out)
    assert robot.errors.dr1 == (0.0, 0.0, 0.0) and robot.errors.dc == (0.0, 0.0, 0.0)
    assert all(abs(v - 0.02) < 0.005 for v in robot.errors.dtheta)
    assert "fitted 6 parameters" in capsys.readouterr().err


def test_distances_file(tmp_path):
    d = tmp_path / "d.csv"
    assert run("simulate-measurements", "--random", 60, "--distances", 50, "--seed", 1, "--out", d) == 0
    head, rows = read(d)
    assert head == cal.DISTANCE_COLUMNS + ["sigma_mm"] and len(rows) == 50
    rep = tmp_path / "r.json"
    assert run("calibrate", "--in", d, "--out", tmp_path / "c.toml", "--report", rep) == 0
    r = json.loads(rep.read_text())
    acts = {u["fixed"]: u["acts_as"] for u in r["identifiability"]["unidentifiable"]}
    assert acts["dd"] == "dd has no effect on the measured distances"
    assert "dalpha_1" in acts and r["residuals_after"]["distance_rms_mm"] < 0.015


def test_pair_plan_simulate_calibrate(tmp_path, capsys):
    """plan --pairs --bar-mm -> simulate-measurements --poses (distance rows) -> calibrate."""
    plan, meas = tmp_path / "pairs.csv", tmp_path / "meas.csv"
    assert run("calibrate", "plan", "--pairs", "--bar-mm", 100, "--n", 30, "--candidates", 600,
               "--random-sets", 10, "--out", plan, "--report", tmp_path / "plan.json") == 0
    assert "30 pose pairs" in capsys.readouterr().err
    head, rows = read(plan)
    assert head == ["pair", *cal.DISTANCE_COLUMNS[:6], "distance_nominal_mm"] and len(rows) == 30
    assert np.allclose([float(r[-1]) for r in rows], 100.0, atol=1e-9)
    rep = json.loads((tmp_path / "plan.json").read_text())
    assert rep["n_pairs"] == 30 and rep["length_mm"] == 100.0
    assert run("simulate-measurements", "--robot", "paper-table2", "--poses", plan, "--seed", 2,
               "--out", meas) == 0
    head, rows = read(meas)
    assert head == ["pair", "distance_nominal_mm", *cal.DISTANCE_COLUMNS, "sigma_mm"] and len(rows) == 30
    assert run("calibrate", "--in", meas, "--out", tmp_path / "c.toml", "--report", tmp_path / "r.json") == 0
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["residuals_after"]["distance_rms_mm"] < 0.015 < r["residuals_before"]["distance_rms_mm"]


def test_pair_plan_usage_errors(tmp_path, capsys):
    out = tmp_path / "p.csv"
    assert run("calibrate", "plan", "--bar-mm", 100, "--out", out) == 1
    assert "use it with --pairs" in capsys.readouterr().err
    assert run("calibrate", "plan", "--pairs", "--frame", "--out", out) == 1
    assert "distances do not depend on the instrument frame" in capsys.readouterr().err
    assert run("calibrate", "plan", "--pairs", "--bar-mm", 500, "--out", out) == 1
    assert "too few well-conditioned pose pairs 500 mm apart" in capsys.readouterr().err
    assert not out.exists()
    bad = tmp_path / "bad.csv"
    bad.write_text("pose,theta1_deg,theta2_deg\n1,40,40\n")
    assert run("simulate-measurements", "--poses", bad, "--out", out) == 1
    err = capsys.readouterr().err
    assert "bad.csv: expected the pose columns theta1_deg, theta2_deg, theta3_deg or the pair columns" in err
    assert not out.exists()


def test_outliers_named_with_robust_loss(files, tmp_path, capsys):
    m = tmp_path / "m.csv"
    assert run("simulate-measurements", "--poses", files / "poses.csv", "--outliers", 0.1, "--seed", 4,
               "--out", m) == 0
    line = [x for x in capsys.readouterr().err.splitlines() if x.startswith("outlier data rows")][0]
    true_rows = {int(v) for v in line.split(":")[1].split()}
    rep = tmp_path / "r.json"
    assert run("calibrate", "--in", m, "--out", tmp_path / "c.toml", "--report", rep, "--loss", "soft_l1") == 0
    found = {o["index"] + 1 for o in json.loads(rep.read_text())["outliers"]}
    assert true_rows and true_rows <= found
    assert all(f"data row {k} " in o["row"] for k, o in zip(sorted(found), json.loads(rep.read_text())["outliers"]))


def test_frame_option(files, tmp_path):
    m = tmp_path / "m.csv"
    assert run("simulate-measurements", "--poses", files / "poses.csv", "--frame-mm", 1200, -300, 400,
               "--frame-deg", 5, 30, -10, "--out", m) == 0
    assert run("calibrate", "--in", m, "--out", tmp_path / "c.toml") == 1  # not aligned
    rep = tmp_path / "r.json"
    assert run("calibrate", "--in", m, "--out", tmp_path / "c.toml", "--frame", "--report", rep) == 0
    r = json.loads(rep.read_text())
    np.testing.assert_allclose(r["frame"]["translation_mm"], [1200, -300, 400], atol=0.5)
    assert r["residuals_after"]["position_rms_mm"] < 0.03


def test_compare_error_map(files, tmp_path, capsys):
    rep = tmp_path / "r.json"
    assert run("calibrate", "--in", files / "meas.csv", "--out", tmp_path / "c.toml", "--report", rep,
               "--compare-error-map") == 0
    c = json.loads(rep.read_text())["error_map_comparison"]
    assert c["model_rms_mm"] < c["map_rms_mm"] < c["nominal_rms_mm"]
    assert "error map vs model" in capsys.readouterr().err


# --------------------------------------------------------------------------- bad input
def _write(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")


def test_bad_rows_fail_and_write_nothing(files, tmp_path, capsys):
    head, rows = read(files / "meas.csv")
    out = tmp_path / "c.toml"
    out.write_text("keep me")
    bad = [list(r) for r in rows]
    bad[2][head.index("y_mm")] = "nan"
    _write(tmp_path / "nan.csv", head, bad)
    assert run("calibrate", "--in", tmp_path / "nan.csv", "--out", out, "--report", tmp_path / "r.json") == 1
    err = capsys.readouterr().err
    assert "data row 3 (line 4): y_mm='nan'" in err
    assert out.read_text() == "keep me" and not (tmp_path / "r.json").exists()
    _write(tmp_path / "few.csv", head, rows[:4])
    assert run("calibrate", "--in", tmp_path / "few.csv", "--out", out) == 1
    assert "at least 6 position rows" in capsys.readouterr().err
    far = [list(r) for r in rows]
    far[5][head.index("y_mm")] = "-2000"
    _write(tmp_path / "far.csv", head, far)
    assert run("calibrate", "--in", tmp_path / "far.csv", "--out", out) == 1
    assert "data row 6 (line 7): point" in capsys.readouterr().err
    ang = [list(r) for r in rows]
    ang[1][head.index("theta2_deg")] = "400"
    _write(tmp_path / "ang.csv", head, ang)
    assert run("calibrate", "--in", tmp_path / "ang.csv", "--out", out) == 1
    assert "outside -180..180 deg" in capsys.readouterr().err
    assert out.read_text() == "keep me"


def test_usage_errors(files, tmp_path, capsys):
    out = tmp_path / "c.toml"
    assert run("calibrate", "--in", files / "meas.csv", "--out", out, "--fit", "da,Re") == 1
    assert "Re_1 acts as da_1" in capsys.readouterr().err
    assert run("calibrate", "--out", out) == 1
    assert "--in" in capsys.readouterr().err
    assert run("calibrate", "--in", files / "meas.csv", "--out", out, "--bound", "da=-1:1") == 1
    assert "unit suffix" in capsys.readouterr().err
    assert run("calibrate", "--in", files / "meas.csv", "--out", out, "--bound", "dtheta_mm=-1:1") == 1
    assert "dtheta is in rad, not mm" in capsys.readouterr().err
    assert run("calibrate", "--in", files / "meas.csv", "--out", tmp_path / "no" / "c.toml") == 1
    assert "does not exist" in capsys.readouterr().err
    assert not out.exists()
    assert run("calibrate", "plan", "--n", "x", "--out", out) == 2
    assert run("calibrate", "plan", "--n", 4, "--out", tmp_path / "p.csv") == 1
    assert "at least 6 poses" in capsys.readouterr().err and not (tmp_path / "p.csv").exists()


@pytest.mark.parametrize("extra", [["--report", "DIR"], ["--plot", "p.xyz"], ["--plot", "DIR"]])
def test_a_bad_later_output_leaves_nothing_written(files, tmp_path, capsys, extra):
    """Every output path is checked before the first is written: a folder as --report, a plot
    format matplotlib does not write."""
    (tmp_path / "DIR").mkdir()
    extra = [str(tmp_path / e) if e in ("DIR", "p.xyz") else e for e in extra]
    out = tmp_path / "o.toml"
    assert run("calibrate", "--in", files / "meas.csv", "--out", out, *extra) == 1
    err = capsys.readouterr().err
    assert "is a folder" in err or "expected a file ending in .png, .svg, .pdf" in err
    assert "Traceback" not in err and not out.exists()
    plan = tmp_path / "pp.csv"
    if extra[0] == "--report":
        assert run("calibrate", "plan", "--n", 10, "--out", plan, *extra) == 1
        assert "is a folder" in capsys.readouterr().err and not plan.exists()


def test_options_before_the_action_word_are_kept(tmp_path):
    """`calibrate --robot R.toml plan ...` plans for R.toml (a smaller robot: workspace radius a/2)."""
    r = tmp_path / "small.toml"
    dc.DeltaRobot(a=150.0, c=300.0).to_toml(r)
    p = tmp_path / "p.csv"
    assert run("calibrate", "--robot", r, "plan", "--n", 10, "--candidates", 300, "--random-sets", 5,
               "--out", p) == 0
    head, rows = read(p)
    xz = np.array([[float(row[4]), float(row[6])] for row in rows])
    assert np.hypot(xz[:, 0], xz[:, 1]).max() <= 75.0 + 1e-9
    y = np.array([float(row[5]) for row in rows])
    assert y.max() <= -300.0 + 1e-9


def test_compensate_with_error_map(tmp_path):
    """`compensate --error-map MEAS.csv`: no model, the map from 200 measured poses of
    paper-table2; the commands, driven on the actual robot, land near the targets."""
    meas = tmp_path / "m.csv"
    assert run("simulate-measurements", "--robot", "paper-table2", "--random", 200, "--seed", 5,
               "--out", meas) == 0
    targets = tmp_path / "t.csv"
    assert run("trajectory", "paper", "--out", targets) == 0
    out = tmp_path / "c.csv"
    assert run("compensate", "--robot", "paper", "--error-map", meas, "--in", targets, "--out", out) == 0
    head, rows = read(out)
    assert head[-2:] == ["converged", "inside_measured_region"]
    theta = np.radians([[float(r[head.index(c)]) for c in ("theta1_deg", "theta2_deg", "theta3_deg")]
                        for r in rows])
    P = np.array([[float(r[head.index(c)]) for c in ("x_mm", "y_mm", "z_mm")] for r in rows])
    reached = dc.DeltaRobot.paper_table2().forward(theta)
    err = np.linalg.norm(reached - P, axis=-1)
    assert np.sqrt(np.mean(err**2)) < 0.05  # uncompensated: about 4 mm
    before = np.array([float(r[head.index("error_before_mm")]) for r in rows])
    assert np.all(before > 2.0) and all(r[head.index("converged")] == "true" for r in rows)
    # one predictor or the other, not both
    assert run("compensate", "--error-map", meas, "--predictor", "exact", "--in", targets,
               "--out", tmp_path / "x.csv") == 2
    assert not (tmp_path / "x.csv").exists()
