"""Firmware interchange (deltacomp.firmware, cli/firmware.py).

Each firmware's published inverse kinematics is written here afresh from its documentation and
source description (Klipper: kin_rotary_delta.c's two-arm solution, the outward elbow;
RepRapFirmware: RotaryDeltaKinematics::Transform's a cos + b sin = c with the lower root of sin;
LinuxCNC: rotarydeltakins' hips at 270/30/150 deg, knee-down positive), reading the exported
text with its own parser (configparser for Klipper's INI syntax, regular expressions for G-code
and HAL), and compared with deltacomp's robot on points across the workspace.
"""

from __future__ import annotations

import configparser
import math
import re

import numpy as np
import pytest

from deltacomp import DeltaRobot
from deltacomp.exceptions import DeltaCompError, RobotFileError
from deltacomp.firmware import (ExportSettings, firmware_robot, get_firmware, remaining_error,
                                unrepresentable, workspace_points)
from deltacomp.geometry import ErrorParams

rng = np.random.default_rng(12)


def _frame(points, psi_deg, z0):
    """The firmwares' Z-up frame as docs/firmware.md states it: X toward psi, Y = -z rotated."""
    p = np.asarray(points, float)
    ps = math.radians(psi_deg)
    x, y = p[..., 0], -p[..., 2]
    return np.stack([x * math.cos(ps) - y * math.sin(ps), x * math.sin(ps) + y * math.cos(ps),
                     p[..., 1] + z0], -1)


def _points(robot, n=120):
    pts = workspace_points(robot)
    return pts[rng.choice(len(pts), n, replace=False)]


# ---------------------------------------------------------------- the firmwares' own equations
def klipper_inverse(P, sr, sh, angle_deg, ua, la):
    """Klipper: rotate into the arm's frame (x radial minus shoulder_radius, y up from the
    shoulder, z lateral), then the elbow on the circle of ua meeting the sphere of la
    (shrunk by the lateral offset): elbow_y = c1 - c2 elbow_x, the root with the larger x."""
    a = math.radians(angle_deg)
    lat = P[..., 1] * math.cos(a) - P[..., 0] * math.sin(a)
    dx = P[..., 0] * math.cos(a) + P[..., 1] * math.sin(a) - sr
    dy = P[..., 2] - sh
    l2 = la**2 - lat**2
    c1 = (dx**2 + dy**2 + ua**2 - l2) / (2 * dy)
    c2 = dx / dy
    # (1 + c2^2) x^2 - 2 c1 c2 x + c1^2 - ua^2 = 0
    qa, qb, qc = 1 + c2**2, -2 * c1 * c2, c1**2 - ua**2
    x = (-qb + np.sqrt(qb**2 - 4 * qa * qc)) / (2 * qa)
    return np.arctan2(c1 - c2 * x, x)


def rrf_inverse(P, tower_deg, U, L, H, R):
    """RepRapFirmware: x along the arm, y across; a = 2U(R - x), b = 2U(H - z), c = L^2 - U^2 -
    (H - z)^2 - (R - x)^2 - y^2; sin(theta) = (bc - a sqrt(a^2 + b^2 - c^2)) / (a^2 + b^2)."""
    t = math.radians(tower_deg)
    x = P[..., 0] * math.cos(t) + P[..., 1] * math.sin(t)
    y = P[..., 1] * math.cos(t) - P[..., 0] * math.sin(t)
    a, b = 2 * U * (R - x), 2 * U * (H - P[..., 2])
    c = L**2 - U**2 - (H - P[..., 2]) ** 2 - (R - x) ** 2 - y**2
    s = (b * c - a * np.sqrt(a**2 + b**2 - c**2)) / (a**2 + b**2)
    return np.arcsin(s)


def linuxcnc_inverse(P, joint, pfr, tl, sl, fr):
    """LinuxCNC: joint 0's thigh in the YZ plane at -Y, joints 1, 2 at 30 and 150 deg; the
    knee at tl from the hip (radius pfr, z = 0) and sl from the ankle (the point moved fr
    outward); angle 0 = horizontal, positive = knee down; the knee farther out."""
    d = math.radians((270.0, 30.0, 150.0)[joint])
    radial = P[..., 0] * math.cos(d) + P[..., 1] * math.sin(d) + fr
    lat = -P[..., 0] * math.sin(d) + P[..., 1] * math.cos(d)
    ax, az = radial - pfr, P[..., 2]  # ankle relative to the hip in the joint's plane
    r2 = sl**2 - lat**2
    dist = np.hypot(ax, az)
    k = (tl**2 + dist**2 - r2) / (2 * dist)
    h = np.sqrt(tl**2 - k**2)
    kx = np.stack([(k * ax - h * az) / dist, (k * ax + h * az) / dist])
    kz = np.stack([(k * az + h * ax) / dist, (k * az - h * ax) / dist])
    pick = np.argmax(kx, axis=0)
    kxx = np.take_along_axis(kx, pick[None], 0)[0]
    kzz = np.take_along_axis(kz, pick[None], 0)[0]
    return np.degrees(np.arctan2(-kzz, kxx))


# ---------------------------------------------------------------- robots
def _klipper_robot():
    """Errors Klipper and RRF can hold: per-chain a, c, alpha, dtheta, clearances; r1 - r2 the
    same on every chain; a tool offset."""
    e = ErrorParams(dr1=(0.03, 0.03, 0.03), dr2=(0.01, 0.01, 0.01),
                    da=tuple(rng.uniform(-0.1, 0.1, 3)), dc=tuple(rng.uniform(-0.1, 0.1, 3)),
                    dalpha=tuple(rng.uniform(-0.01, 0.01, 3)), dtheta=tuple(rng.uniform(-0.01, 0.01, 3)),
                    Re=tuple(rng.uniform(0, 0.02, 3)), rho=tuple(rng.uniform(0, 0.02, 3)), dd=0.05)
    return DeltaRobot(r1=200.0, r2=150.0, a=200.0, c=400.0, d=20.0, errors=e)


def _linuxcnc_robot():
    """What LinuxCNC can hold: the same lengths on every chain, no angle errors, d = 0."""
    e = ErrorParams(dr1=0.03, dr2=0.01, da=0.05, dc=-0.04, Re=0.01, rho=0.02)
    return DeltaRobot(r1=200.0, r2=150.0, a=200.0, c=400.0, d=0.0, errors=e)


SETTINGS = ExportSettings(bed_depth=600.0, home_theta=math.radians(-25.0))


def _parse_klipper(text):
    cp = configparser.ConfigParser(inline_comment_prefixes=("#", ";"))
    cp.read_string(text)
    steppers = [cp[s] for s in ("stepper_a", "stepper_b", "stepper_c")]
    return (cp["printer"].getfloat("shoulder_radius"), cp["printer"].getfloat("shoulder_height"),
            [(s.getfloat("angle"), s.getfloat("upper_arm_length"), s.getfloat("lower_arm_length"),
              s.getfloat("position_endstop")) for s in steppers])


def _parse_gcode(text, code):
    line = next(ln for ln in text.splitlines() if ln.startswith(code))
    return {m.group(1): [float(v) for v in m.group(2).split(":")]
            for m in re.finditer(r"([A-Z])([-0-9.:]+)", line.split(None, 1)[1])}


# ---------------------------------------------------------------- against the published equations
def test_klipper_angles_match_published_equations():
    robot = _klipper_robot()
    text = get_firmware("klipper").export(robot, SETTINGS)
    sr, sh, arms = _parse_klipper(text)
    pts = _points(robot)
    theta = robot.inverse(pts)  # commanded; the arm stands at theta + dtheta
    P = _frame(pts, 30.0, 600.0)
    dth = np.array(robot.errors.dtheta)
    for i, (ang, ua, la, pe) in enumerate(arms):
        s = klipper_inverse(P, sr, sh, ang, ua, la)
        np.testing.assert_allclose(s, -(theta[:, i] + dth[i]), atol=1e-9, rtol=0)
        # position_endstop: Klipper's arm angle with the tool at the centre at that height is
        # the arm's angle when its switch triggers (home_theta + dtheta, down-positive)
        s_home = klipper_inverse(np.array([0.0, 0.0, pe]), sr, sh, ang, ua, la)
        assert s_home == pytest.approx(-(math.radians(-25.0) + dth[i]), abs=1e-12)


def test_rrf_angles_match_published_equations():
    robot = _klipper_robot()
    text = get_firmware("rrf").export(robot, SETTINGS)
    m669, m666 = _parse_gcode(text, "M669"), _parse_gcode(text, "M666")
    assert m669["K"] == [10.0]
    pts = _points(robot)
    theta = robot.inverse(pts)
    P = _frame(pts, -150.0, 600.0)
    dth = np.array(robot.errors.dtheta)
    amax = m669["A"][1]
    for i, (tower, corr) in enumerate(zip((-150.0, -30.0, 90.0), "XYZ")):
        ang = rrf_inverse(P, tower + m669[corr][0], m669["U"][i], m669["L"][i], m669["H"][i],
                          m669["R"][0])
        np.testing.assert_allclose(ang, -(theta[:, i] + dth[i]), atol=1e-9, rtol=0)
        # the switch: A max + M666 is the arm's angle at the trigger
        assert math.radians(amax + m666[corr][0]) == pytest.approx(
            -(math.radians(-25.0) + dth[i]), abs=1e-12)


def test_linuxcnc_angles_match_published_equations():
    robot = _linuxcnc_robot()
    text = get_firmware("linuxcnc").export(robot, SETTINGS)
    pins = dict(re.findall(r"^setp rotarydeltakins\.(\w+) (\S+)$", text, re.M))
    v = {k: float(x) for k, x in pins.items()}
    assert sorted(v) == ["footradius", "platformradius", "shinlength", "thighlength"]
    pts = _points(robot)
    theta = np.degrees(robot.inverse(pts))
    P = _frame(pts, 270.0, 0.0)
    for j in range(3):
        ang = linuxcnc_inverse(P, j, v["platformradius"], v["thighlength"], v["shinlength"],
                               v["footradius"])
        np.testing.assert_allclose(np.radians(ang), np.radians(theta[:, j]), atol=1e-9, rtol=0)


# ---------------------------------------------------------------- round trip, what is lost
@pytest.mark.parametrize("name,make", [("klipper", _klipper_robot), ("rrf", _klipper_robot),
                                       ("linuxcnc", _linuxcnc_robot)])
def test_round_trip_representable(name, make):
    robot = make()
    fw = get_firmware(name)
    back = fw.import_text(fw.export(robot, SETTINGS), "x", ExportSettings())
    want, got = robot.chains(), back.chains()
    for q in ("a", "c", "alpha", "dtheta", "D"):
        np.testing.assert_allclose(getattr(got, q), getattr(want, q), atol=1e-9, rtol=0)
    np.testing.assert_allclose(got.r1 - got.r2, want.r1 - want.r2, atol=1e-9, rtol=0)
    assert unrepresentable(name, robot, SETTINGS) == []
    err = remaining_error(robot, firmware_robot(name, robot, SETTINGS), workspace_points(robot))
    assert err.n_used == err.n_points and err.max_mm < 1e-9
    # exporting the imported robot again gives the same numbers
    again = fw.export(back, SETTINGS)
    assert fw.import_text(again, "y", ExportSettings()).chains().a.tolist() == got.a.tolist()


def test_klipper_lists_per_chain_radius_and_measures_it():
    robot = _klipper_robot().with_errors(dr1=(0.05, -0.05, 0.0), dr2=(0.0, 0.0, 0.0))
    lost = unrepresentable("klipper", robot, SETTINGS)
    assert [(u.name, u.chain) for u in lost] == [("r1 - r2", 1), ("r1 - r2", 2)]
    assert [u.value for u in lost] == pytest.approx([0.05, -0.05], abs=1e-12)
    err = remaining_error(robot, firmware_robot("klipper", robot, SETTINGS), workspace_points(robot))
    assert 1e-3 < err.max_mm < 0.5 and 0 < err.rms_mm <= err.max_mm


def test_klipper_zero_shoulder_radius_written_positive():
    # the paper's robot has r1 = r2; Klipper refuses shoulder_radius <= 0
    robot = DeltaRobot.paper()
    sr, _, _ = _parse_klipper(get_firmware("klipper").export(robot, ExportSettings()))
    assert sr > 0
    lost = unrepresentable("klipper", robot)
    assert {u.name for u in lost} == {"r1 - r2"} and len(lost) == 3


def test_linuxcnc_lists_per_chain_and_angles():
    robot = DeltaRobot.paper_table2()
    lost = unrepresentable("linuxcnc", robot)
    names = {(u.name, u.chain) for u in lost}
    assert ("alpha", 1) in names and ("dtheta", 3) in names
    assert all(u.value == pytest.approx(math.degrees(0.02)) for u in lost)
    err = remaining_error(robot, firmware_robot("linuxcnc", robot), workspace_points(robot))
    assert err.max_mm > 1.0
    # d is listed too
    lost = unrepresentable("linuxcnc", DeltaRobot(d=30.0))
    assert [(u.name, u.chain, u.value) for u in lost] == [("d", None, 30.0)]


def test_paper_table2_klipper_and_rrf_hold_it():
    robot = DeltaRobot.paper_table2()
    assert unrepresentable("rrf", robot) == []
    err = remaining_error(robot, firmware_robot("rrf", robot), workspace_points(robot))
    assert err.max_mm < 1e-9


def test_remaining_error_shape_checked():
    r = DeltaRobot.paper()
    with pytest.raises(DeltaCompError, match=r"\(\.\.\., 3\).*\(4, 2\)"):
        remaining_error(r, r, np.zeros((4, 2)))


# ---------------------------------------------------------------- bad configurations
KLIPPER_OK = """[printer]
kinematics: rotary_delta
shoulder_radius: 50
shoulder_height: 580
[stepper_a]
upper_arm_length: 200
lower_arm_length: 400
position_endstop: 250
[stepper_b]
[stepper_c]
"""


def test_klipper_defaults_and_save_config():
    r = get_firmware("klipper").import_text(KLIPPER_OK, "p.cfg", ExportSettings())
    assert np.degrees(r.chains().alpha).tolist() == pytest.approx([0.0, 120.0, 240.0])
    assert r.d == 0.0 and r.r1 - r.r2 == pytest.approx(50.0)
    saved = KLIPPER_OK + "#*# <---------------------- SAVE_CONFIG ---------------------->\n" \
        "#*# [printer]\n#*# shoulder_radius = 51.5\n"
    r = get_firmware("klipper").import_text(saved, "p.cfg", ExportSettings())
    assert r.r1 - r.r2 == pytest.approx(51.5)
    # a real printer.cfg's block starts with Klipper's banner lines
    banner = KLIPPER_OK + ("#*# <---------------------- SAVE_CONFIG ---------------------->\n"
                           "#*# DO NOT EDIT THIS BLOCK OR BELOW. The contents are auto-generated.\n"
                           "#*#\n#*# [printer]\n#*# shoulder_radius = 51.5\n")
    r = get_firmware("klipper").import_text(banner, "p.cfg", ExportSettings())
    assert r.r1 - r.r2 == pytest.approx(51.5)


@pytest.mark.parametrize("edit,match", [
    (("shoulder_height: 580\n", ""), r"p\.cfg: \[printer\] shoulder_height: missing"),
    (("shoulder_radius: 50", "shoulder_radius: 5O"), r"p\.cfg:3: \[printer\] shoulder_radius: expected a number"),
    (("kinematics: rotary_delta", "kinematics: delta"), r"p\.cfg:2: \[printer\] kinematics: 'delta' is not"),
    (("upper_arm_length: 200", "upper_arm_length: -200"), r"p\.cfg:6: \[stepper_a\] upper_arm_length: .*> 0"),
    (("[stepper_c]\n", ""), r"\[stepper_c\]: missing section"),
    (("position_endstop: 250", "position_endstop: 250\nposition_endstop: 251"), r"p\.cfg:9: .*given twice"),
    (("position_endstop: 250", "position_endstop: 5000"), r"p\.cfg:8: \[stepper_a\] position_endstop: 5000 mm cannot be reached"),
])
def test_klipper_bad_config_named(edit, match):
    text = KLIPPER_OK.replace(*edit)
    with pytest.raises(RobotFileError, match=match):
        get_firmware("klipper").import_text(text, "p.cfg", ExportSettings())


@pytest.mark.parametrize("text,match", [
    ("M669 K6 U200 L400 H500 R50\n", r"c\.g:1: M669 K6: not a rotary delta"),
    ("G28\nM669 K10 U200:x:200 L400 H500 R50\n", r"c\.g:2: parameter U: expected a number, got 'x'"),
    ("M669 K10 U200:200 L400 H500 R50\n", r"c\.g:1: parameter U: expected 1 or 3"),
    ("M669 K10 U200 L400 H500:501:500 R50\n", r"c\.g:1: M669 H: per-arm bearing heights"),
    ("M669 K10 U200 L400 H500\n", r"c\.g: M669 R: missing"),
    ("M669 K10 U200 L400 H500 R50 Q3\n", r"c\.g:1: M669 Q: unknown"),
    ("M665 R100\n", r"c\.g: no 'M669 K10' line"),
])
def test_rrf_bad_config_named(text, match):
    with pytest.raises(RobotFileError, match=match):
        get_firmware("rrf").import_text(text, "c.g", ExportSettings())


@pytest.mark.parametrize("text,match", [
    ("setp rotarydeltakins.platformradius 200\n", r"r\.hal: missing rotarydeltakins\.thighlength"),
    ("setp rotarydeltakins.thigh 200\n", r"r\.hal:1: rotarydeltakins\.thigh: unknown pin"),
    ("loadrt rotarydeltakins\nsetp rotarydeltakins.shinlength abc\n", r"r\.hal:2: .*expected a number"),
])
def test_linuxcnc_bad_config_named(text, match):
    with pytest.raises(RobotFileError, match=match):
        get_firmware("linuxcnc").import_text(text, "r.hal", ExportSettings())


def test_unknown_firmware():
    with pytest.raises(DeltaCompError, match=r"firmware 'marlin': unknown; known: \['klipper', 'linuxcnc', 'rrf'\]"):
        get_firmware("marlin")


# ---------------------------------------------------------------- CLI
def _parser():
    from deltacomp.cli import firmware as cli_fw
    from deltacomp.cli._common import ArgumentParser

    p = ArgumentParser(prog="deltacomp")
    cli_fw.register(p.add_subparsers(dest="command", required=True))
    return p


def _run(argv):
    import contextvars

    args = _parser().parse_args(argv)
    # in a context of its own, as cli.main runs a command: `export` selects the NumPy backend
    # for itself, which must not stay selected for the tests after this one
    return contextvars.copy_context().run(args.func, args)


def test_cli_export_import(tmp_path, capsys):
    cfg = tmp_path / "printer.cfg"
    assert _run(["export", "klipper", "--robot", "paper-table2", "--out", str(cfg)]) == 0
    err = capsys.readouterr().err
    assert "r1 - r2 (chain 1): -0.001 mm" in err
    assert re.search(r"remaining error of the firmware's model: max \S+ mm, RMS \S+ mm", err)
    assert "deltacomp gcode" in err
    out = tmp_path / "r.toml"
    assert _run(["import", "klipper", "--in", str(cfg), "--out", str(out)]) == 0
    back = DeltaRobot.from_toml(out)
    want = DeltaRobot.paper_table2().chains()
    np.testing.assert_allclose(back.chains().dtheta, want.dtheta, atol=1e-12)
    np.testing.assert_allclose(back.chains().a, want.a, atol=1e-12)


def test_cli_bad_config_writes_nothing(tmp_path):
    cfg = tmp_path / "bad.cfg"
    cfg.write_text(KLIPPER_OK.replace("shoulder_radius: 50", "shoulder_radius: fifty"))
    out = tmp_path / "r.toml"
    with pytest.raises(RobotFileError, match=r"bad\.cfg:3: \[printer\] shoulder_radius"):
        _run(["import", "klipper", "--in", str(cfg), "--out", str(out)])
    assert not out.exists()


def test_cli_usage_errors(capsys):
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(["export", "grbl", "--out", "x"])
    assert exc.value.code == 2
    assert "invalid choice: 'grbl'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parser().parse_args(["export", "rrf", "--bed-depth-mm", "-5", "--out", "x"])
    assert "--bed-depth-mm" in capsys.readouterr().err


def test_package_functions_and_stdout(tmp_path, capsys):
    from deltacomp.firmware import export_config, import_config

    robot = _klipper_robot()
    text = export_config("rrf", robot, SETTINGS)
    back = import_config("rrf", text)
    np.testing.assert_allclose(back.chains().a, robot.chains().a, atol=1e-12)
    assert _run(["export", "rrf", "--robot", "paper", "--out", "-"]) == 0
    out = capsys.readouterr()
    assert out.out.startswith("; RepRapFirmware") and "M669 K10" in out.out
    assert "remaining error" in out.err and "remaining error" not in out.out


def test_export_refuses_bed_above_tool(tmp_path):
    from deltacomp.firmware import export_config

    with pytest.raises(RobotFileError, match=r"klipper: shoulder_height = bed depth 20 - d 30 mm is not positive"):
        export_config("klipper", DeltaRobot(d=30.0), ExportSettings(bed_depth=20.0))
    with pytest.raises(RobotFileError, match=r"rrf: H = bed depth 20 - d 30 mm is not positive"):
        export_config("rrf", DeltaRobot(d=30.0), ExportSettings(bed_depth=20.0))
    robot_file = tmp_path / "r.toml"
    DeltaRobot(d=30.0).to_toml(robot_file)
    out = tmp_path / "p.cfg"
    with pytest.raises(RobotFileError, match="not positive"):
        _run(["export", "klipper", "--bed-depth-mm", "20", "--robot", str(robot_file), "--out", str(out)])
    assert not out.exists()
