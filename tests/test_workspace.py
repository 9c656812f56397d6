"""Workspace grids, reachability and conditioning maps, accuracy maps and their figures."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

import deltacomp as dc
from deltacomp.kinematics import conditioning
from deltacomp.tolerance import Tolerances
from deltacomp.workspace import GridSpec, accuracy_map, workspace_map

SPEC = "plane=xz,y_mm=-500,x_mm=-150:150:31,z_mm=-150:150:31"


def test_parse_and_points():
    g = GridSpec.parse(SPEC)
    assert g.plane == "xz" and g.x_mm == (-150.0, 150.0, 31) and g.y_mm == (-500.0, -500.0, 1)
    assert g.shape == (1, 31, 31) and g.n_points == 961
    p = g.points()
    assert p.shape == (1, 31, 31, 3)
    # slice, vertical (z), horizontal (x)
    assert p[0, 0, 0].tolist() == [-150.0, -500.0, -150.0]
    assert p[0, 0, 1].tolist() == [-140.0, -500.0, -150.0]
    assert p[0, 1, 0].tolist() == [-150.0, -500.0, -140.0]
    assert g.cell_area_mm2() == pytest.approx(100.0)
    assert GridSpec.parse(str(g)) == g


def test_plane_inferred_and_slices():
    g = GridSpec.parse("x_mm=-100:100:5, y_mm=-560:-440:3, z_mm=0")
    assert g.plane == "xy" and g.slice_axis == "z" and g.shape == (1, 3, 5)
    g = GridSpec.parse("plane=zx,x_mm=-100:100:5,y_mm=-560:-440:3,z_mm=-50:50:11")
    assert g.slice_axis == "y" and g.shape == (3, 5, 11)
    p = g.points()
    assert np.all(p[1, ..., 1] == -500.0)
    assert p[0, 0, 1, 2] - p[0, 0, 0, 2] == pytest.approx(10.0)  # horizontal axis is z


@pytest.mark.parametrize("spec, message", [
    ("plane=xz,y_mm=-500,x_mm=-150:150:31", "missing ['z_mm']"),
    ("plane=xx,y_mm=-500,x_mm=0,z_mm=0", "two different axes"),
    ("plane=xz,y_mm=-500,x_mm=-150:150,z_mm=0", "start:stop:count"),
    ("plane=xz,y_mm=-500,x_mm=-150:150:2.5,z_mm=0", "whole number"),
    ("plane=xz,y_mm=-500,x_mm=-150:150:0,z_mm=0", "whole number >= 1"),
    ("plane=xz,y_mm=abc,x_mm=0,z_mm=0", "'y_mm=abc'"),
    ("plane=xz,w_mm=1,y_mm=-500,x_mm=0,z_mm=0", "unknown key 'w_mm'"),
    ("plane=xz,y_mm=-500,y_mm=-400,x_mm=0,z_mm=0", "given twice"),
    ("y_mm=-500,x_mm=-1:1:3,z_mm=-1:1:3,foo", "expected key=value"),
    ("x_mm=-1:1:3,y_mm=-500:-400:3,z_mm=-1:1:3", "give plane="),
    ("plane=xz,y_mm=-500,x_mm=1:2:1,z_mm=0", "count of 1 needs start == stop"),
    ("plane=xz,y_mm=-500,x_mm=0:1e9:3000,z_mm=0:1:3000", "more than"),
])
def test_bad_grid_spec(spec, message):
    with pytest.raises(dc.DeltaCompError) as exc:
        GridSpec.parse(spec)
    assert message in str(exc.value)


def test_workspace_map_matches_kinematics(paper):
    ws = workspace_map(paper, "plane=xz,y_mm=-560:-440:2,x_mm=-300:300:25,z_mm=-300:300:25")
    pts = ws.points.reshape(-1, 3)
    inv = paper.solve_inverse(pts)
    assert np.array_equal(ws.reachable.reshape(-1), inv.reachable)
    assert np.array_equal(ws.reason.reshape(-1, 3), inv.reason)
    ok = inv.reachable
    assert 0 < ok.sum() < ok.size  # the grid crosses the boundary
    c = conditioning(pts[ok], inv.theta[ok], paper.chains())
    np.testing.assert_array_equal(ws.cond.reshape(-1)[ok], c.cond)
    assert np.all(np.isnan(ws.cond.reshape(-1)[~ok]))
    area = ws.reachable_area_mm2()
    assert area.shape == (2,) and np.all(area == ws.reachable.sum((1, 2)) * 25.0**2)
    s = ws.summary()
    assert s["reachable"] == int(ok.sum()) and len(s["slices"]) == 2 and s["slices"][0]["y_mm"] == -560.0
    # the centre is reachable and well conditioned
    assert ws.reachable[0, 12, 12] and 1 <= ws.cond[0, 12, 12] < 10


def test_accuracy_map(paper):
    t = Tolerances.paper_table2()
    am = accuracy_map(paper, t, "plane=xz,y_mm=-500,x_mm=-300:300:7,z_mm=-300:300:7", 400, seed=1)
    ws = am.workspace
    assert am.result.points.shape[0] == ws.reachable.sum()
    m = am.percentile_map(95)
    assert m.shape == ws.reachable.shape
    assert np.all(np.isnan(m[~ws.reachable])) and np.all(m[ws.reachable] > 0)
    assert np.array_equal(m[ws.reachable], am.result.percentiles[:, 3, 1])
    with pytest.raises(dc.DeltaCompError, match="not computed"):
        am.percentile_map(90)
    with pytest.raises(dc.DeltaCompError, match="quantity"):
        am.percentile_map(95, "dw")


def test_grid_with_no_reachable_point(paper):
    with pytest.raises(dc.DeltaCompError, match="no grid point is reachable"):
        accuracy_map(paper, Tolerances.paper_table2(), "plane=xz,y_mm=-100,x_mm=-50:50:3,z_mm=-50:50:3", 10)


def test_figures(paper, trajectory):
    from matplotlib.figure import Figure

    from deltacomp.plotting import (
        plot_accuracy_map,
        plot_conditioning_map,
        plot_error_histogram,
        plot_percentile_bands,
        plot_source_shares,
    )

    t = Tolerances.paper_table2()
    res = dc.run_monte_carlo(paper, t, trajectory, 300, spec_mm=8.0)
    am = accuracy_map(paper, t, "plane=xz,y_mm=-500,x_mm=-300:300:9,z_mm=-300:300:9", 100)
    figs = [plot_error_histogram(res), plot_error_histogram(res, "dy"), plot_percentile_bands(res),
            plot_source_shares(res), plot_accuracy_map(am), plot_conditioning_map(am.workspace),
            plot_conditioning_map(am.workspace, field="parallel")]
    import matplotlib.pyplot as plt

    for f in figs:
        assert isinstance(f, Figure)
        plt.close(f)
    fig, ax = plt.subplots()
    assert plot_percentile_bands(res, dc.paper_times(), xlabel="t (s)", ax=ax) is fig
    plt.close(fig)
