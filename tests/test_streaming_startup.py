"""Start-up and the streaming hot path (issue 14): what a command imports, the lazy package
names, the per-command parser, the cell-length check from the offsets, the writer's column
text and the compiled amplification bound."""

from __future__ import annotations

import subprocess
import sys
from importlib import import_module

import numpy as np
import pytest

import deltacomp as dc
from deltacomp.cli import COMMAND_MODULES, COMMANDS, build_parser
from deltacomp.cli._common import ArgumentParser
from deltacomp.exceptions import InputFileError
from deltacomp.io import ChunkReader, ChunkWriter
from deltacomp.io._read import MAX_CELL_CHARS

XYZ = ["x_mm", "y_mm", "z_mm"]


def test_commands_table_names_every_command_of_every_module():
    seen = {}
    for module in COMMAND_MODULES:
        p = ArgumentParser(prog="x")
        sub = p.add_subparsers()
        import_module(f"deltacomp.cli.{module}").register(sub)
        for name in sub.choices:
            seen[name] = module
    assert seen == COMMANDS


def test_a_command_parser_parses_as_the_full_one():
    argv = ["ik", "--in", "a.csv", "--out", "b.csv", "--passive"]
    full = vars(build_parser().parse_args(argv))
    one = vars(build_parser("ik").parse_args(argv))
    assert full == one


def test_every_public_name_resolves_and_star_import_works():
    for name in dc.__all__:
        assert getattr(dc, name) is not None, name
        assert name in dir(dc)
    ns: dict = {}
    exec("from deltacomp import *", ns)
    assert set(dc.__all__) <= set(ns)
    assert dc.compensate is import_module("deltacomp.compensation").compensate
    assert dc.tolerance is import_module("deltacomp.tolerance")  # a submodule by its name
    assert not hasattr(dc, "no_such_name")
    with pytest.raises(AttributeError, match="no_such_name"):
        dc.no_such_name  # noqa: B018


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint(' '.join(sys.modules))"],
                         capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_import_deltacomp_leaves_the_analyses_unimported():
    mods = _modules_after("import deltacomp")
    for heavy in ("deltacomp.calibration", "deltacomp.tolerance", "deltacomp.workspace",
                  "deltacomp.errormap", "deltacomp.reports", "deltacomp.compensation",
                  "matplotlib", "scipy", "dask", "numba", "pyarrow"):
        assert heavy not in mods, heavy
    assert "deltacomp.families.linear" in mods  # the families register themselves at import


def test_ik_imports_only_what_it_runs(tmp_path):
    src = tmp_path / "p.csv"
    src.write_text("x_mm,y_mm,z_mm\n0,-500,0\n10,-520,5\n")
    mods = _modules_after(
        "from deltacomp.cli import main\n"
        f"assert main(['ik', '--in', {str(src)!r}, '--out', {str(tmp_path / 'a.csv')!r}]) == 0")
    for heavy in ("deltacomp.calibration", "deltacomp.tolerance", "deltacomp.workspace",
                  "deltacomp.errormap", "deltacomp.reports", "deltacomp.cli.calibrate",
                  "deltacomp.cli.tolerance", "matplotlib", "dask", "pyarrow.parquet", "numba",
                  "pyarrow.compute", "numpy.ma"):
        assert heavy not in mods, heavy  # 2 rows: the NumPy path, numba never imported
    assert (tmp_path / "a.csv").read_text().startswith("x_mm,y_mm,z_mm,theta1_deg")


@pytest.mark.parametrize("command", [["errors", "--model", "exact"], ["compensate", "--predictor", "exact"], ["fk"]])
def test_point_file_commands_leave_pyarrow_compute_and_numpy_ma_unimported(tmp_path, command):
    """Their common paths cast through io._read.arrow_cast and build Arrow arrays from buffers:
    neither pyarrow.compute (~30 ms of start-up) nor numpy.ma (~10 ms) is imported."""
    src = tmp_path / "p.csv"
    if command[0] == "fk":
        src.write_text("theta1_deg,theta2_deg,theta3_deg\n10,12,9\n0,0,0\n")
    else:
        src.write_text("x_mm,y_mm,z_mm,label\n0,-500,0,a\n10,-520,5,b\n")
    mods = _modules_after(
        "from deltacomp.cli import main\n"
        f"assert main({command + ['--in', str(src), '--out', str(tmp_path / 'o.csv')]!r}) == 0")
    assert "pyarrow.compute" not in mods and "numpy.ma" not in mods


def test_unknown_command_still_gets_did_you_mean(capsys):
    from deltacomp.cli import main

    with pytest.raises(SystemExit) as e:
        main(["ikk", "--in", "a.csv"])
    assert e.value.code == 2
    assert "ik" in capsys.readouterr().err


# --------------------------------------------------------------------------- reading
def test_cell_length_check_from_offsets_counts_characters_not_bytes(tmp_path):
    """A cell of 40,000 two-byte characters (80,000 bytes, above the limit in bytes) is
    accepted in a later block; one of limit + 1 ASCII characters there is named by its line."""
    rows = ["x_mm,y_mm,z_mm,note"] + [f"{i},-500,0,a" for i in range(60_000)]
    ok = rows + ["1,-500,0," + "\u00e9" * 40_000]
    p = tmp_path / "ok.csv"
    p.write_text("\n".join(ok) + "\n", encoding="utf-8")
    with ChunkReader(p, XYZ, block_bytes=(1 << 20) + 1) as r:
        n = sum(len(c) for c in r)
    assert n == 60_001
    bad = rows + ["1,-500,0," + "b" * (MAX_CELL_CHARS + 1)]
    p.write_text("\n".join(bad) + "\n", encoding="utf-8")
    with pytest.raises(InputFileError, match=r"line 60002, column 'note'.*65,537 characters"):
        with ChunkReader(p, XYZ, block_bytes=(1 << 20) + 1) as r:
            for _ in r:
                pass


def test_line_numbers_stay_right_over_many_blocks(tmp_path):
    """The newline count is taken once per block: the line named for a bad cell in a late
    block (with comment lines in earlier blocks) is still the file's."""
    lines = ["# head", "x_mm,y_mm,z_mm"]
    for i in range(90_000):
        lines.append("# a comment" if i % 1000 == 7 else f"{i},-500,0")
    lines.append("1,-500,zz")
    p = tmp_path / "p.csv"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFileError, match=rf"data row 89911 \(line {len(lines)}\), column 'z_mm': 'zz'"):
        with ChunkReader(p, XYZ, block_bytes=(1 << 20) + 1, chunk_rows=7_000) as r:
            for _ in r:
                pass


# --------------------------------------------------------------------------- writing
def test_writer_mixes_numbers_and_quoted_text(tmp_path):
    import csv

    x = np.array([0.1, 1e-7, -2.5, 1e22, 123456.789])
    note = np.array(["a,b", 'say "hi"', "plain", "", "x\ny"], dtype=object)
    out = tmp_path / "o.csv"
    with ChunkWriter(out, ["x", "n", "k", "ok", "note"]) as w:
        w.write({"x": x, "n": np.arange(5), "k": x.astype(np.float32), "ok": x > 0, "note": note})
        w.write({"x": x[:2], "n": np.arange(2), "k": x[:2].astype(np.float32), "ok": x[:2] > 0,
                 "note": np.array(["p", "q"], dtype=object)})
    rows = list(csv.reader(out.open(newline="")))
    assert rows[0] == ["x", "n", "k", "ok", "note"]
    assert [float(r[0]) for r in rows[1:]] == list(x) + list(x[:2])  # round-trip exact
    assert [r[0] for r in rows[1:3]] == ["0.1", "1e-7"]  # shortest digits, Arrow's layout
    assert [r[4] for r in rows[1:]] == list(note) + ["p", "q"]
    assert [r[3] for r in rows[1:6]] == ["true", "true", "false", "true", "true"]


def test_single_text_column_with_empty_cells(tmp_path):
    out = tmp_path / "o.csv"
    with ChunkWriter(out, ["note"]) as w:
        w.write({"note": np.array(["a", "", "b"], dtype=object)})
    assert out.read_text() == 'note\na\n""\nb\n'


# --------------------------------------------------------------------------- amplification
@pytest.mark.parametrize("name", ["paper", "paper-table2"])
def test_compiled_amplification_bound_agrees_with_numpy(name):
    pytest.importorskip("numba")
    from deltacomp import _fast
    from deltacomp._chains import param_table
    from deltacomp.cli._common import _amplification_bound

    robot = dc.load_robot(name)
    rng = np.random.default_rng(3)
    p = rng.uniform([-150, -650, -150], [150, -350, 150], (20_000, 3))
    with dc.backend("numba"):
        res = robot.solve_inverse(p)
    p, th = p[res.reachable], res.theta[res.reachable]
    ref = _amplification_bound(p, th, robot.chains())
    got = _fast.amplification_bound(p, th, param_table(robot.chains()))
    assert got.shape == ref.shape and len(got) > 1000
    assert np.all(got >= 1.0)  # a bound of a length >= 1 mm/mm
    np.testing.assert_allclose(got, ref, rtol=1e-11)
    # the bound is above the exact amplification (what the CLI's threshold test relies on)
    exact = dc.amplification(robot, p[:500], th[:500]).length
    assert np.all(got[:500] >= exact * (1 - 1e-12))


def test_compiled_amplification_bound_refuses_many_robots_and_bad_shapes():
    pytest.importorskip("numba")
    from deltacomp import _fast
    from deltacomp._chains import param_table

    table = param_table(dc.DeltaRobot.paper().chains())
    assert _fast.amplification_bound(np.zeros((2, 3)), np.zeros((2, 3)), np.stack([table] * 2)) is None
    with pytest.raises(ValueError, match=r"\(n, 3\).*\(2, 2\)"):
        _fast.amplification_bound(np.zeros((2, 2)), np.zeros((2, 3)), table)
    assert _fast.amplification_bound(np.zeros((0, 3)), np.zeros((0, 3)), table).shape == (0,)
