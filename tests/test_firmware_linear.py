"""Firmware interchange of the linear Delta (deltacomp.firmware.linear, linear_klipper, marlin,
linear_rrf; cli/firmware.py).

Each firmware's published linear-delta kinematics is written here afresh, from its
documentation and source description, not from deltacomp's modules:

* Klipper (klippy/kinematics/delta.py): towers at ``delta_radius (cos angle, sin angle)``,
  carriage ``z + sqrt(arm^2 - dx^2 - dy^2)``, the carriage coordinate at the endstop trigger
  ``position_endstop + sqrt(arm^2 - delta_radius^2)``;
* Marlin (delta.cpp recalc_delta_settings, delta.h DELTA_Z, motion.cpp homing): towers at
  ``R (cos, sin)(210/330/90 + X/Y/Z)``, rods ``L + A/B/C``, after the trigger the carriage moves
  by ``M666 <= 0`` and the position is set to ``(0, 0, H)``;
* RepRapFirmware (LinearDeltaKinematics::Recalc, Transform): tower A at ``-(R cos(30 + X), R
  sin(30 + X))``, B at ``(R cos(30 - Y), -R sin(30 - Y))``, C at ``(-R sin Z, R cos Z)``, carriage
  ``sqrt(L^2 - dx^2 - dy^2) + z + x A/100 + y B/100``, at the trigger ``H + sqrt(L^2 - R^2) + M666``.

The exported text is read with the test's own parsers (configparser, regular expressions). A
firmware and deltacomp's robot agree when they put each carriage the same distance below its
endstop trigger for every tool point: ``s_fw(p) - F_i = s_robot(p) - E_i`` (``F_i`` the
firmware's carriage coordinate at the trigger, ``E_i`` the robot's commanded endstop).
"""

from __future__ import annotations

import configparser
import math
import re

import numpy as np
import pytest

import deltacomp as dc
from deltacomp.exceptions import DeltaCompError, ParameterError, RobotFileError
from deltacomp.firmware import (LinearExportSettings, config_family, export_config,
                                firmware_robot, get_firmware, import_config, remaining_error,
                                unrepresentable, workspace_points)
from deltacomp.linear import LinearDeltaRobot, LinearErrorParams

rng = np.random.default_rng(13)


@pytest.fixture(autouse=True)
def _numpy_backend():
    # the firmware commands run on the NumPy reference (a few hundred points)
    with dc.backend("numpy"):
        yield


def _holdable():
    """Errors all three firmwares hold: tower angles, rod lengths, endstops, the tool's height,
    one common radius error."""
    e = LinearErrorParams(dradius=0.4, dangle=tuple(rng.uniform(-0.008, 0.008, 3)),
                          darm=tuple(rng.uniform(-0.3, 0.3, 3)), dendstop=tuple(rng.uniform(-2, 2, 3)),
                          dtool_z=1.5)
    return LinearDeltaRobot(delta_radius=130.0, arm_length=270.0, endstop=(310.0, 312.0, 309.0),
                            errors=e)


def _full():
    """The holdable robot plus what no firmware holds: per-tower radii, tilts, a side offset."""
    return _holdable().with_errors(dradius=(0.5, -0.3, 0.4), tilt_radial=(0.002, 0.0, -0.001),
                                   tilt_tangential=(0.0, 0.0015, 0.0), dtool_x=0.3, dtool_y=-0.2)


def _printer_points(robot, n=150):
    pts = workspace_points(robot)
    return robot.to_machine(pts[rng.choice(len(pts), n, replace=False)])


# ---------------------------------------------------------------- the test's own parsers
def _klipper(text):
    cp = configparser.ConfigParser(inline_comment_prefixes=("#", ";"))
    cp.read_string(text)
    assert cp["printer"]["kinematics"] == "delta"
    steppers = [cp[s] for s in ("stepper_a", "stepper_b", "stepper_c")]
    return (cp["printer"].getfloat("delta_radius"),
            [(s.getfloat("angle"), s.getfloat("arm_length"), s.getfloat("position_endstop"))
             for s in steppers])


def _gcode(text, code):
    lines = [ln for ln in text.splitlines() if ln.startswith(code + " ")]
    assert len(lines) == 1, lines
    return {m.group(1): [float(v) for v in m.group(2).split(":")]
            for m in re.finditer(r"([A-Z])([-0-9.:]+)", lines[0].split(None, 1)[1])}


# ---------------------------------------------------------------- the firmwares' own equations
def klipper_carriages(P, radius, towers):
    """(carriage coordinates (N, 3), trigger coordinates (3,))."""
    s, trig = [], []
    for angle, arm, pe in towers:
        tx, ty = radius * math.cos(math.radians(angle)), radius * math.sin(math.radians(angle))
        s.append(P[:, 2] + np.sqrt(arm**2 - (P[:, 0] - tx) ** 2 - (P[:, 1] - ty) ** 2))
        trig.append(pe + math.sqrt(arm**2 - radius**2))
    return np.stack(s, -1), np.array(trig)


def marlin_carriages(P, m665, m666):
    L, R, H = m665["L"][0], m665["R"][0], m665["H"][0]
    s, trig = [], []
    for base, trim, rodtrim, adj in zip((210.0, 330.0, 90.0), "XYZ", "ABC", "XYZ"):
        a = math.radians(base + m665[trim][0])
        rod = L + m665[rodtrim][0]
        tx, ty = R * math.cos(a), R * math.sin(a)
        s.append(P[:, 2] + np.sqrt(rod**2 - (P[:, 0] - tx) ** 2 - (P[:, 1] - ty) ** 2))
        # after the trigger the carriage moves by M666 (<= 0), then it is at the inverse of (0, 0, H)
        trig.append(H + math.sqrt(rod**2 - R**2) - m666[adj][0])
    return np.stack(s, -1), np.array(trig)


def rrf_carriages(P, m665, m666):
    R, H = m665["R"][0], m665["H"][0]
    L = m665["L"] * 3 if len(m665["L"]) == 1 else m665["L"]
    X, Y, Z = (math.radians(m665[k][0]) for k in "XYZ")
    towers = [(-(R * math.cos(math.radians(30) + X)), -(R * math.sin(math.radians(30) + X))),
              (R * math.cos(math.radians(30) - Y), -(R * math.sin(math.radians(30) - Y))),
              (-(R * math.sin(Z)), R * math.cos(Z))]
    xt, yt = m666.get("A", [0.0])[0] * 0.01, m666.get("B", [0.0])[0] * 0.01
    s, trig = [], []
    for (tx, ty), d, adj in zip(towers, L, "XYZ"):
        s.append(np.sqrt(d**2 - (P[:, 0] - tx) ** 2 - (P[:, 1] - ty) ** 2) + P[:, 2]
                 + P[:, 0] * xt + P[:, 1] * yt)
        trig.append(H + math.sqrt(d**2 - R**2) + m666[adj][0])
    return np.stack(s, -1), np.array(trig)


def _firmware_side(name, text, P):
    if name == "klipper":
        radius, towers = _klipper(text)
        return klipper_carriages(P, radius, towers)
    m665, m666 = _gcode(text, "M665"), _gcode(text, "M666")
    return (marlin_carriages if name == "marlin" else rrf_carriages)(P, m665, m666)


def _below_trigger_difference(name, robot):
    """max |(s_fw - F) - (s_robot - E)| over points of the grid, mm."""
    text = export_config(name, robot)
    P = _printer_points(robot)
    s_fw, trig = _firmware_side(name, text, P)
    s_robot = robot.inverse(robot.to_paper(P))
    return float(np.max(np.abs((s_fw - trig) - (s_robot - np.array(robot.endstop)))))


# ---------------------------------------------------------------- against the published equations
@pytest.mark.parametrize("name", ["klipper", "marlin", "rrf"])
def test_carriages_match_published_equations(name):
    assert _below_trigger_difference(name, _holdable()) < 1e-9


@pytest.mark.parametrize("name", ["klipper", "marlin", "rrf"])
def test_carriages_match_on_many_printers(name):
    # issue 13's range of printers, towers given in any turn (-150 = 210 deg), holdable errors
    gen = np.random.default_rng(5)
    for _ in range(12):
        e = LinearErrorParams(dradius=float(gen.uniform(-1, 1)),
                              dangle=tuple(gen.uniform(-0.009, 0.009, 3)),
                              darm=tuple(gen.uniform(-0.3, 0.3, 3)),
                              dendstop=tuple(gen.uniform(-2, 2, 3)), dtool_z=float(gen.uniform(-3, 3)))
        towers = np.radians([-150.0, 330.0, 90.0 - 360.0 * gen.integers(0, 2)])
        robot = LinearDeltaRobot(delta_radius=float(gen.uniform(100, 150)),
                                 arm_length=float(gen.uniform(215, 300)), tower_angle=tuple(towers),
                                 endstop=tuple(gen.uniform(300, 320, 3)), errors=e)
        assert _below_trigger_difference(name, robot) < 1e-9
        assert unrepresentable(name, robot) == []


@pytest.mark.parametrize("name", ["klipper", "marlin", "rrf"])
def test_nominal_robot_commands_equal(name):
    # without errors the firmware's carriage coordinates are the robot's commands themselves
    robot = LinearDeltaRobot.example()
    text = export_config(name, robot)
    P = _printer_points(robot)
    s_fw, trig = _firmware_side(name, text, P)
    np.testing.assert_allclose(trig, robot.endstop, atol=1e-9, rtol=0)
    np.testing.assert_allclose(s_fw, robot.inverse(robot.to_paper(P)), atol=1e-9, rtol=0)


@pytest.mark.parametrize("name", ["klipper", "marlin", "rrf"])
def test_what_cannot_be_held_shows_in_the_equations(name):
    # the same check fails where the firmware cannot represent the robot: it can fail
    assert _below_trigger_difference(name, _full()) > 1e-3


def test_marlin_adjustments_negative_and_klipper_endstop_is_centre_height():
    robot = _holdable()
    m666 = _gcode(export_config("marlin", robot), "M666")
    adj = [m666[k][0] for k in "XYZ"]
    assert max(adj) == 0.0 and min(adj) < 0.0  # Marlin refuses positive adjustments
    # Klipper's position_endstop: the nozzle height at the bed centre when the endstop triggers
    radius, towers = _klipper(export_config("klipper", robot))
    centre = robot.to_paper(np.zeros((1, 3)))
    s = robot.inverse(centre)[0]
    for i, (_, arm, pe) in enumerate(towers):
        # the carriage is at the trigger (commanded E_i) when the nozzle is at pe over the centre
        lift = robot.endstop[i] - s[i]
        assert pe == pytest.approx(lift, abs=1e-9)
    # RRF normalises its adjustments to a zero mean, as its auto-calibration does
    m666 = _gcode(export_config("rrf", robot), "M666")
    assert sum(m666[k][0] for k in "XYZ") == pytest.approx(0.0, abs=1e-9)
    assert m666["A"] == [0.0] and m666["B"] == [0.0]


# ---------------------------------------------------------------- round trips, what is lost
@pytest.mark.parametrize("name", ["klipper", "marlin", "rrf"])
def test_round_trip_holdable(name):
    robot = _holdable()
    back = import_config(name, export_config(name, robot), "x")
    assert isinstance(back, LinearDeltaRobot)
    want, got = robot.chains(), back.chains()
    for q in ("radius", "angle", "arm"):
        np.testing.assert_allclose(getattr(got, q), getattr(want, q), atol=1e-9, rtol=0)
    np.testing.assert_allclose(got.carriage + got.tool_z, want.carriage + want.tool_z, atol=1e-9, rtol=0)
    np.testing.assert_allclose(back.endstop, robot.endstop, atol=0, rtol=0)  # the header's
    assert unrepresentable(name, robot) == []
    err = remaining_error(robot, firmware_robot(name, robot), workspace_points(robot))
    assert err.n_used == err.n_points == 847 and err.max_mm < 1e-9
    # the imported robot exported again: the same configuration to 1e-9
    again = import_config(name, export_config(name, back), "y")
    for q in ("radius", "angle", "arm", "carriage"):
        np.testing.assert_allclose(getattr(again.chains(), q), getattr(got, q), atol=1e-9, rtol=0)


@pytest.mark.parametrize("name", ["klipper", "marlin", "rrf"])
def test_nominal_round_trip_is_the_robot(name):
    robot = LinearDeltaRobot(delta_radius=120.0, arm_length=240.0, endstop=280.0, min_z=0.0)
    back = import_config(name, export_config(name, robot), "x")
    assert back.delta_radius == 120.0 and back.arm_length == 240.0
    np.testing.assert_allclose(np.degrees(back.tower_angle), [210.0, 330.0, 90.0], atol=1e-12)
    np.testing.assert_allclose(back.errors.as_vector(), 0.0, atol=1e-9)


@pytest.mark.parametrize("name", ["klipper", "marlin", "rrf"])
def test_without_header_the_firmware_coordinates(name):
    robot = _holdable()
    text = "\n".join(ln for ln in export_config(name, robot).splitlines() if "deltacomp:" not in ln)
    back = import_config(name, text, "x")
    ch = robot.chains()
    # endstop = the firmware's coordinate at the trigger = E + dendstop + dtool_z, no errors
    np.testing.assert_allclose(back.endstop, np.array(robot.endstop) + ch.carriage + ch.tool_z[0],
                               atol=1e-9, rtol=0)
    np.testing.assert_allclose(back.errors.dendstop, 0.0, atol=1e-9)


@pytest.mark.parametrize("name", ["klipper", "marlin", "rrf"])
def test_lists_what_cannot_be_held_and_measures_it(name):
    robot = _full()
    lost = unrepresentable(name, robot)
    got = {(u.name, u.chain): u.value for u in lost}
    assert set(got) == {("delta_radius", 1), ("delta_radius", 2), ("delta_radius", 3),
                        ("tilt_radial", 1), ("tilt_radial", 3), ("tilt_tangential", 2),
                        ("dtool_x", None), ("dtool_y", None)}
    # actual minus firmware: the radii about their mean (0.2), the tilts in degrees
    assert got[("delta_radius", 1)] == pytest.approx(0.3, abs=1e-12)
    assert got[("delta_radius", 2)] == pytest.approx(-0.5, abs=1e-12)
    assert got[("tilt_radial", 1)] == pytest.approx(math.degrees(0.002), abs=1e-12)
    assert got[("dtool_y", None)] == pytest.approx(-0.2, abs=1e-12)
    assert "(tower A)" in str(next(u for u in lost if u.name == "delta_radius"))
    err = remaining_error(robot, firmware_robot(name, robot), workspace_points(robot))
    assert 0.05 < err.max_mm < 5.0 and 0 < err.rms_mm <= err.max_mm


def test_the_three_firmwares_model_the_same_robot():
    # one radius, per-tower angles and rods in all three: the same model, the same error
    robot = _full()
    errs = [remaining_error(robot, firmware_robot(n, robot), workspace_points(robot)).max_mm
            for n in ("klipper", "marlin", "rrf")]
    assert max(errs) - min(errs) < 1e-9


def test_workspace_grid():
    robot = LinearDeltaRobot.example()
    k = robot.to_machine(workspace_points(robot))
    assert k.shape == (847, 3)
    assert k[:, 2].min() == 0.0 and 50.0 < k[:, 2].max() < 54.0  # capped by the 300 mm endstops
    assert np.hypot(k[:, 0], k[:, 1]).max() == pytest.approx(98.0)  # 0.7 R
    assert robot.inverse(robot.to_paper(k)).max() < 300.0
    tall = LinearDeltaRobot(endstop=None)
    assert tall.to_machine(workspace_points(tall))[:, 2].max() == pytest.approx(100.0)


def test_endstop_needed_and_settings():
    robot = LinearDeltaRobot()  # the minimal file: no endstop_mm
    with pytest.raises(ParameterError, match="no endstop_mm.*--endstop-mm"):
        export_config("klipper", robot)
    text = export_config("klipper", robot, LinearExportSettings(endstop=290.0))
    assert import_config("klipper", text, "x").endstop == (290.0, 290.0, 290.0)
    with pytest.raises(ParameterError, match="LinearExportSettings"):
        from deltacomp.firmware import ExportSettings

        export_config("rrf", robot, ExportSettings(bed_depth=100.0))


# ---------------------------------------------------------------- families
ROTARY_RRF = "M669 K10 U200 L400 H500 R50\n"


def test_config_family():
    robot = _holdable()
    assert config_family("klipper", export_config("klipper", robot)) == "linear"
    assert config_family("klipper", export_config("klipper", dc.DeltaRobot.paper())) == "rotary"
    assert config_family("rrf", export_config("rrf", robot)) == "linear"
    assert config_family("rrf", ROTARY_RRF) == "rotary"
    assert config_family("rrf", "M669 K3\nM665 L250 R140 H300\n") == "linear"
    assert config_family("marlin", "") == "linear" and config_family("linuxcnc", "") == "rotary"
    assert isinstance(import_config("rrf", ROTARY_RRF, "c.g"), dc.DeltaRobot)
    with pytest.raises(RobotFileError, match=r"p\.cfg:2: \[printer\] kinematics: 'corexy' is not a delta"):
        config_family("klipper", "[printer]\nkinematics: corexy\n", "p.cfg")


def test_registry():
    assert get_firmware("marlin", "linear").name == "marlin"
    with pytest.raises(DeltaCompError, match=r"'marlin': unknown; known: .* linear-Delta format only"):
        get_firmware("marlin")
    with pytest.raises(DeltaCompError, match=r"'linuxcnc': no linear-Delta format; known: \['klipper', 'marlin', 'rrf'\]"):
        get_firmware("linuxcnc", "linear")


# ---------------------------------------------------------------- bad configurations
KLIPPER_OK = """[printer]
kinematics: delta
delta_radius: 140
[stepper_a]
arm_length: 250
position_endstop: 300
[stepper_b]
angle: 330.5
[stepper_c]
"""


def test_klipper_defaults_and_save_config():
    r = import_config("klipper", KLIPPER_OK, "p.cfg")
    assert np.degrees(r.tower_angle).tolist() == pytest.approx([210.0, 330.5, 90.0])
    assert r.arm_length == 250.0 and r.errors.darm == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(r.endstop, 300.0 + math.sqrt(250.0**2 - 140.0**2))
    saved = KLIPPER_OK + "#*# <---------------------- SAVE_CONFIG ---------------------->\n" \
        "#*# [printer]\n#*# delta_radius = 141.5\n#*# [stepper_c]\n#*# arm_length = 251.0\n"
    r = import_config("klipper", saved, "p.cfg")
    assert r.delta_radius == 141.5 and r.errors.darm == (0.0, 0.0, 1.0)


@pytest.mark.parametrize("edit,match", [
    (("delta_radius: 140\n", ""), r"p\.cfg: \[printer\] delta_radius: missing"),
    (("delta_radius: 140", "delta_radius: l40"), r"p\.cfg:3: \[printer\] delta_radius: expected a number"),
    (("arm_length: 250", "arm_length: 130"), r"p\.cfg:5: \[stepper_a\] arm_length: expected a number > delta_radius 140 mm, got 130"),
    (("angle: 330.5", "angle: nan"), r"p\.cfg:8: \[stepper_b\] angle: expected a finite number"),
    (("[stepper_c]\n", ""), r"p\.cfg: \[stepper_c\]: missing section"),
    (("position_endstop: 300\n", ""), r"p\.cfg: \[stepper_a\] position_endstop: missing"),
    (("angle: 330.5", "angle: 210"), r"p\.cfg: the configuration is not a deltacomp robot: .*towers? 1 and 2|chains 1 and 2"),
])
def test_klipper_bad_config_named(edit, match):
    text = KLIPPER_OK.replace(*edit)
    with pytest.raises(RobotFileError, match=match) as exc:
        import_config("klipper", text, "p.cfg", family="linear")
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("text,match", [
    ("M665 L250 R140 H300\nM666 X0.5 Y0 Z0\n", r"m\.g:2: M666 X0\.5: Marlin's endstop adjustments must be <= 0"),
    ("M665 L250 R140 H300 Q2\n", r"m\.g:1: M665 Q: unknown delta parameter"),
    ("G28\nM665 L250 R1x0 H300\n", r"m\.g:2: M665 R \(delta radius, mm\): expected a number, got '1x0'"),
    ("M665 L250 H300\n", r"m\.g: M665 R: missing"),
    ("G28\nM104 S200\n", r"m\.g: no M665 line"),
    ("M665 L250 R140 H300 C-120\n", r"m\.g:1: M665 C-120: a rod trim of -120 mm is more than 5 %"),
    ("M665 L217 R105 H60 S200 B80\n", r"m\.g:1: M665 B80: .*in Marlin 1\.1, B was the calibration radius"),
    ("M665 L145 R140 H300 C-6\n", r"m\.g:1: M665 L \+ C: the rod of tower C, 139 mm, must exceed"),
    ("M665 L250 R140 H300 X\n", r"m\.g:1: M665: expected a parameter letter and its value"),
    ("M665 L250 R140 H300 L251\n", r"m\.g:1: M665 L: given twice"),
])
def test_marlin_bad_config_named(text, match):
    with pytest.raises(RobotFileError, match=match) as exc:
        import_config("marlin", text, "m.g")
    assert "\n" not in str(exc.value)


def test_marlin_reads_m503_report():
    report = ("echo:; Delta settings: L<diagonal rod> R<radius> H<height> S<segments/s> XYZ<tower "
              "angle trim> ABC<rod trim>\necho:  M665 L250.00 R140.00 H280.00 S200.00 X0.50 Y-0.20 "
              "Z0.00 A0.10 B0.00 C0.00\necho:; Endstop adjustment:\necho:  M666 X-0.40 Y0.00 Z-1.00\n")
    r = import_config("marlin", report, "m503.txt")
    np.testing.assert_allclose(np.degrees(r.tower_angle), [210.5, 329.8, 90.0], atol=1e-12)
    np.testing.assert_allclose(r.chains().arm, [250.1, 250.0, 250.0], atol=1e-12)
    base = np.sqrt(np.array([250.1, 250.0, 250.0]) ** 2 - 140.0**2)
    np.testing.assert_allclose(r.endstop, 280.0 + base - np.array([-0.4, 0.0, -1.0]), atol=1e-9)


@pytest.mark.parametrize("text,match", [
    ("M665 L250 R140 H300\nM666 X0 Y0 Z0 A0.1 B0\n", r"c\.g:2: M666 A0\.1: a bed tilt"),
    ("M665 L250:251 R140 H300\n", r"c\.g:1: M665 L: expected 1 or 3 values"),
    ("M669 K10\nM665 L250 R140 H300\n", r"c\.g:1: M669 K10: a rotary delta"),
    ("M665 L250 R140 H300 Q1\n", r"c\.g:1: M665 Q: unknown linear delta parameter"),
    ("M665 L250 R140\n", r"c\.g: M665 H: missing"),
    ("M665 L250 R140 H3OO\n", r"c\.g:1: M665 H \(homed height, mm\): expected a number, got '3OO'"),
    ("M665 L250:250:100 R140 H300\n", r"c\.g:1: M665 L: the rods 250:250:100 mm must exceed"),
    ("M665 L250 R140 H300\nM666 X0 W1\n", r"c\.g:2: M666 W: unknown"),
])
def test_rrf_bad_config_named(text, match):
    with pytest.raises(RobotFileError, match=match) as exc:
        import_config("rrf", text, "c.g", family="linear")
    assert "\n" not in str(exc.value)


def test_bad_header_named():
    text = export_config("rrf", _holdable()).replace("endstop_mm=", "endstop_mm=1,2,")
    with pytest.raises(RobotFileError, match=r"c\.g:3: deltacomp header endstop_mm: expected 3"):
        import_config("rrf", text, "c.g")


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


@pytest.mark.parametrize("name,suffix", [("klipper", "cfg"), ("marlin", "gcode"), ("rrf", "g")])
def test_cli_export_import(name, suffix, tmp_path, capsys):
    robot_file = tmp_path / "printer.toml"
    robot = _full()
    robot.to_toml(robot_file)
    cfg = tmp_path / f"delta.{suffix}"
    assert _run(["export", name, "--robot", str(robot_file), "--out", str(cfg)]) == 0
    err = capsys.readouterr().err
    assert "cannot hold 8 parameter(s)" in err
    assert re.search(r"  delta_radius \(tower A\): \+0\.3 mm", err)
    assert re.search(r"  tilt_radial \(tower A\): \+0\.114592 deg", err)
    assert re.search(r"remaining error of the firmware's model: max \S+ mm, RMS \S+ mm over 847 of 847", err)
    assert "deltacomp gcode --robot" in err
    out = tmp_path / "fw.toml"
    assert _run(["import", name, "--in", str(cfg), "--out", str(out)]) == 0
    back = dc.load_robot(str(out))
    assert isinstance(back, LinearDeltaRobot)
    np.testing.assert_allclose(back.chains().arm, robot.chains().arm, atol=1e-12)
    np.testing.assert_allclose(back.endstop, robot.endstop, atol=0)


def test_cli_holdable_says_so(tmp_path, capsys):
    assert _run(["export", "marlin", "--robot", "printer", "--out", "-"]) == 0
    out = capsys.readouterr()
    assert out.out.startswith("; Marlin") and "M665 L250 R140" in out.out
    assert "holds every effective parameter" in out.err and "remaining error" not in out.out
    m = re.search(r"remaining error of the firmware's model: max (\S+) mm, RMS (\S+) mm", out.err)
    assert float(m.group(1)) < 1e-9 and float(m.group(2)) <= float(m.group(1))
    assert "deltacomp gcode" not in out.err  # nothing left to compensate


@pytest.mark.parametrize("argv,match", [
    (["export", "marlin", "--robot", "paper"], r"marlin: no rotary-Delta format"),
    (["export", "linuxcnc", "--robot", "printer"], r"linuxcnc: no linear-Delta format"),
    (["export", "rrf", "--robot", "printer", "--bed-depth-mm", "500"], r"--bed-depth-mm: only for rotary"),
    (["export", "rrf", "--robot", "paper", "--endstop-mm", "300"], r"--endstop-mm: only for linear"),
])
def test_cli_family_mismatch(argv, match, tmp_path):
    out = tmp_path / "x.cfg"
    with pytest.raises(DeltaCompError, match=match):
        _run(argv + ["--out", str(out)])
    assert not out.exists()


def test_cli_endstop_option(tmp_path):
    robot_file = tmp_path / "min.toml"
    robot_file.write_text('[robot]\nfamily = "linear"\n[geometry]\ndelta_radius_mm = 140.0\n'
                          'arm_length_mm = 250.0\ntower_angle_deg = [210.0, 330.0, 90.0]\n')
    out = tmp_path / "k.cfg"
    with pytest.raises(ParameterError, match="--endstop-mm"):
        _run(["export", "klipper", "--robot", str(robot_file), "--out", str(out)])
    assert not out.exists()
    assert _run(["export", "klipper", "--robot", str(robot_file), "--endstop-mm", "295",
                 "--out", str(out)]) == 0
    assert "# deltacomp: endstop_mm=295,295,295" in out.read_text()


def test_cli_bad_config_writes_nothing(tmp_path):
    cfg = tmp_path / "bad.gcode"
    cfg.write_text("M665 L250 R140 H300\nM666 X1 Y0 Z0\n")
    out = tmp_path / "r.toml"
    with pytest.raises(RobotFileError, match=r"bad\.gcode:2: M666 X1"):
        _run(["import", "marlin", "--in", str(cfg), "--out", str(out)])
    assert not out.exists()
    cfg.write_text("M665 L250 R140 H300\n")
    with pytest.raises(DeltaCompError, match=r"--r2-mm: only for rotary"):
        _run(["import", "rrf", "--in", str(cfg), "--r2-mm", "100", "--out", str(out)])
    assert not out.exists()


def test_cli_import_chooses_the_family(tmp_path):
    out = tmp_path / "r.toml"
    rot = tmp_path / "rot.g"
    rot.write_text(export_config("rrf", dc.DeltaRobot.paper_table2()))
    assert _run(["import", "rrf", "--in", str(rot), "--out", str(out)]) == 0
    assert isinstance(dc.load_robot(str(out)), dc.DeltaRobot)
    lin = tmp_path / "lin.g"
    lin.write_text(export_config("rrf", LinearDeltaRobot.example()))
    assert _run(["import", "rrf", "--in", str(lin), "--out", str(out)]) == 0
    back = dc.load_robot(str(out))
    assert isinstance(back, LinearDeltaRobot) and back.endstop == (300.0, 300.0, 300.0)
