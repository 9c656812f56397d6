"""Smoke test of benchmarks/bench_linear_probe.py's firmware half (issue 13, item 5): its own
linear-Delta kinematics and the RepRapFirmware / Klipper fits, on 2 printers."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_linear_probe.py"


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(BENCH.parent))
    try:
        spec = importlib.util.spec_from_file_location("bench_linear_probe", BENCH)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod  # its dataclasses look their module up there
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop("bench_linear_probe", None)
        sys.path.remove(str(BENCH.parent))


def endstop_only(bench, seed=3):
    """2 printers whose only errors are their endstops (+-2 mm)."""
    errors = {"endstop_mm": 2.0}
    return bench.sample_printers(2, np.random.default_rng(seed), errors)


def test_kinematics_round_trip_and_nominal_formula(bench):
    pr = bench.sample_printers(2, np.random.default_rng(1))
    vol = bench.volume_grid(pr.bed_radius)
    s = bench.inverse(pr.true, vol)
    assert np.all(np.isfinite(s))
    np.testing.assert_allclose(bench.forward(pr.true, s), vol, atol=1e-9)
    # the nominal robot: s_i = z + sqrt(L^2 - (x - R cos t_i)^2 - (y - R sin t_i)^2)
    t = np.radians(bench.TOWER_DEG)
    R, L = pr.nominal.radius[:, None, :], pr.nominal.arm[:, None, :]
    ref = vol[..., 2:3] + np.sqrt(L**2 - (vol[..., :1] - R * np.cos(t)) ** 2 - (vol[..., 1:2] - R * np.sin(t)) ** 2)
    np.testing.assert_allclose(bench.inverse(pr.nominal, vol), ref, atol=1e-9)


def test_probe_rows_put_the_actual_tool_on_the_bed(bench):
    pr = bench.sample_printers(2, np.random.default_rng(2))
    s, z = bench.simulate_probe(pr, bench.rrf_points(pr.bed_radius), 0.0, np.random.default_rng(0))
    assert np.max(np.abs(bench.forward(pr.true, s)[..., 2])) < 1e-9
    assert np.max(np.abs(z)) > 0.1  # the firmware's own model reports the errors as heights


@pytest.mark.parametrize("method", ["RRF 6", "RRF 7", "RRF 9", "Klipper 6"])
def test_firmware_fits_remove_endstop_errors(bench, method):
    pr = endstop_only(bench)
    rng = np.random.default_rng(0)
    pattern = bench.klipper_points(pr.bed_radius) if method.startswith("Klipper") else bench.rrf_points(pr.bed_radius)
    s, _ = bench.simulate_probe(pr, pattern, bench.NOISE_MM, rng)
    before = bench.errors_left(bench.towers_command(pr.nominal), np.zeros((2, 2)), pr.true, pr.bed_radius)
    assert np.all(before["h_max"] > 0.3)  # the uncalibrated printer is far off: the check below can fail
    if method.startswith("Klipper"):
        model, slope, rounds = bench.klipper_calibrate(pr.nominal, s, 6)
        assert np.all(rounds < 10000)
    else:
        model, slope = bench.rrf_calibrate(pr.nominal, s, int(method.split()[1]))
    after = bench.errors_left(bench.towers_command(model), slope, pr.true, pr.bed_radius)
    assert np.all(after["h_max"] < 0.05), after["h_max"]


def test_main_firmware_half_runs(bench, capsys):
    assert bench.main(["--printers", "2", "--methods", "rrf,klipper"]) == 0
    out = capsys.readouterr().out
    assert "| RRF 6-factor | RRF 13 |" in out and "| Klipper DELTA_CALIBRATE (6) | Klipper 7 |" in out
    assert "sigma_min / sigma_max" in out


def test_unknown_method_is_refused(bench, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(["--printers", "2", "--methods", "rrf,marlin"])
    assert exc.value.code == 2
    assert "--methods: unknown method(s) marlin" in capsys.readouterr().err


def test_truth_agrees_with_deltacomps_linear_robot(bench):
    """The benchmark's true printers, as deltacomp LinearDeltaRobots with the same errors, give the
    same carriages and tool points (so deltacomp is fitted to the model it can hold)."""
    dc = pytest.importorskip("deltacomp")
    if not hasattr(dc, "LinearDeltaRobot"):
        pytest.skip("no linear family")
    pr = bench.sample_printers(2, np.random.default_rng(4))
    vol = bench.volume_grid(pr.bed_radius)
    s = bench.inverse(pr.true, vol)
    for i in range(2):
        rob = bench.deltacomp_true(pr, i)
        np.testing.assert_allclose(np.asarray(rob.inverse(rob.to_paper(vol[i]))), s[i], atol=1e-9)
        np.testing.assert_allclose(rob.to_machine(rob.forward(s[i])), vol[i], atol=1e-9)


def test_deltacomp_half_fits_klippers_7_points_without_a_fallback(bench, capsys):
    """Klipper's 7 points: deltacomp's default (capped for want of rows) and its level-bed option,
    no fallback; the level bed fits what Klipper fits, so it leaves Klipper's height error (per
    printer, measured equal to 1e-4 mm on the 50 of the benchmark)."""
    pytest.importorskip("deltacomp")
    pr = bench.sample_printers(2, np.random.default_rng(5))
    s, _ = bench.simulate_probe(pr, bench.klipper_points(pr.bed_radius), bench.NOISE_MM, np.random.default_rng(6))
    model, slope, _ = bench.klipper_calibrate(pr.nominal, s, 6)
    klipper = bench.errors_left(bench.towers_command(model), slope, pr.true, pr.bed_radius)["h_rms"]
    starts = bench.deltacomp_robots(pr)
    level = bench.deltacomp_fits(starts, s, level=True)
    free = bench.deltacomp_fits(starts, s)
    assert not level["fallback"] and not free["fallback"]
    assert all(len(n) == 5 for n in level["names_all"])  # + the bed height: Klipper's 6
    h = bench.errors_left(level["command"], level["slope"], pr.true, pr.bed_radius)["h_rms"]
    np.testing.assert_allclose(h, klipper, rtol=0.1)
    assert bench.main(["--printers", "2", "--methods", "deltacomp"]) == 0
    out = capsys.readouterr().out
    assert "| deltacomp | Klipper 7 |" in out and "| deltacomp level bed | Klipper 7 |" in out
    assert "refused" not in out
