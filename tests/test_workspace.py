"""Workspace grids, reachability and conditioning maps, accuracy maps and their figures."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

import deltacomp as dc
from deltacomp.kinematics import pose_conditioning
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
    c = pose_conditioning(pts[ok], inv.theta[ok], paper.chains())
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


# --------------------------------------------------------------------------- singular poses
WIDE = "plane=xz,y_mm=-500,x_mm=-400:400:81,z_mm=-400:400:81"  # 10 mm steps
CIRCLE_500 = np.sqrt(400.0**2 - 300.0**2)  # the sphere |p - (0, -200, 0)| = 400 at y = -500: 264.6 mm


@pytest.fixture(scope="module")
def wide():
    return workspace_map(dc.DeltaRobot.paper(), WIDE)


def test_singular_sphere():
    from deltacomp.workspace import singular_sphere

    centre, radius = singular_sphere(dc.DeltaRobot.paper())
    assert centre.tolist() == [0.0, -200.0, 0.0] and radius == 400.0
    # errors do not matter (nominal geometry); r1 != r2 has no common sphere
    assert singular_sphere(dc.DeltaRobot.paper_table2())[1] == 400.0
    assert singular_sphere(dc.DeltaRobot(r1=200, r2=50, a=200, c=400, d=0)) is None
    assert singular_sphere(dc.DeltaRobot(r1=100, r2=100, a=150, c=500, d=20))[0].tolist() == [0.0, -170.0, 0.0]


def test_amplification_and_near_singular_on_the_grid(wide, paper):
    from deltacomp.kinematics import DEFAULT_MAX_AMPLIFICATION, pose_amplification

    ok = wide.reachable
    a = pose_amplification(wide.points[ok], wide.theta[ok], paper.chains())
    np.testing.assert_array_equal(wide.amplification.length[ok], a.length)
    np.testing.assert_array_equal(wide.amplification.joint[ok], a.joint)
    assert np.all(np.isnan(wide.amplification.length[~ok]))
    assert wide.max_amplification == DEFAULT_MAX_AMPLIFICATION
    np.testing.assert_array_equal(wide.near_singular, ok & (wide.amplification.length > 15.0))
    # near-singular points exist on the slice, the centre is not one of them and is well conditioned
    assert wide.near_singular.sum() > 20
    centre = (0, 40, 40)
    assert wide.points[centre].tolist() == [0.0, -500.0, 0.0]
    assert wide.reachable[centre] and not wide.near_singular[centre]
    assert 1.0 <= wide.amplification.length[centre] < 5.0
    # every near-singular point is close to the singular sphere (within 2 grid steps)
    r = np.linalg.norm(wide.points[wide.near_singular] - [0.0, -200.0, 0.0], axis=-1)
    assert np.all(np.abs(r - 400.0) < 20.0)
    # a lower threshold flags more points, a higher one fewer
    lo = workspace_map(paper, WIDE, max_amplification=5.0)
    hi = workspace_map(paper, WIDE, max_amplification=100.0)
    assert hi.near_singular.sum() < wide.near_singular.sum() < lo.near_singular.sum()
    assert np.all(hi.near_singular <= wide.near_singular) and np.all(wide.near_singular <= lo.near_singular)


@pytest.mark.parametrize("bad", [0.5, float("nan"), float("inf"), -3.0])
def test_bad_max_amplification(paper, bad):
    with pytest.raises(dc.DeltaCompError, match="max_amplification"):
        workspace_map(paper, SPEC, max_amplification=bad)


def test_signed_parallel_and_other_mode(wide, paper):
    from deltacomp.workspace import _chain_angles

    ok = wide.reachable
    d = wide.parallel_signed
    np.testing.assert_array_equal(np.abs(d[ok]), wide.parallel[ok])
    assert np.all(d[ok] > 0)  # oriented: the working mode positive
    other = (wide.reason == 4).all(axis=-1)
    assert other.sum() > 10 and np.all(d[other] < 0)  # the other assembly mode: the other sign
    assert np.all(np.isnan(d[~ok & ~other]))
    # each chain's own solution is the inverse's wherever the inverse accepts the point
    th, why = _chain_angles(wide.points[ok], paper.chains())
    np.testing.assert_array_equal(th, wide.theta[ok])
    assert np.all(why == 0)


def test_singular_locus_at_y500_lies_on_the_sphere(wide):
    L = wide.singular_locus(0)
    assert L.shape[1] == 3 and len(L) > 20
    assert np.all(L[:, 1] == -500.0)
    r = np.hypot(L[:, 0], L[:, 2])
    assert np.all(np.abs(r - CIRCLE_500) < 10.0)  # within a grid step
    # only part of the circle is singular: arcs around the directions 0, 120 and 240 deg
    # (there chains 2 and 3, 3 and 1, 1 and 2 stand vertical), not the directions between them
    phi = np.degrees(np.arctan2(-L[:, 2], L[:, 0])) % 360.0  # the chains' angle alpha about Y
    gap = np.min(np.abs(((phi[:, None] - [0.0, 120.0, 240.0]) + 180.0) % 360.0 - 180.0), axis=1)
    assert np.all(gap < 45.0)
    s = wide.summary()
    sl = s["slices"][0]
    assert sl["singular_sphere_circle_radius_mm"] == pytest.approx(CIRCLE_500)
    lo, hi = sl["singular_locus"]["axis_distance_mm"]
    assert CIRCLE_500 - 10 < lo <= hi < CIRCLE_500 + 10
    assert s["singular_sphere"]["centre_mm"] == [0.0, -200.0, 0.0] and s["singular_sphere"]["radius_mm"] == 400.0


def test_summary_of_the_near_singular_points(wide):
    s = wide.summary()
    sl = s["slices"][0]
    ns = wide.near_singular[0]
    assert s["near_singular"] == sl["near_singular"] == int(ns.sum()) > 0
    assert s["max_amplification_mm_per_mm"] == 15.0
    assert s["near_singular_fraction_of_reachable"] == pytest.approx(ns.sum() / wide.reachable.sum())
    p = wide.points[0][ns]
    rad = np.hypot(p[:, 0], p[:, 2])
    reg = sl["near_singular_region"]
    assert reg["x_mm"] == [p[:, 0].min(), p[:, 0].max()] and reg["z_mm"] == [p[:, 2].min(), p[:, 2].max()]
    assert reg["axis_distance_mm"] == pytest.approx([rad.min(), rad.max()])
    # the disc free of near-singular points: every reachable point inside it is below the threshold
    free = sl["amplification_free_axis_distance_mm"]
    assert CIRCLE_500 - 30 < free < CIRCLE_500
    pts = wide.points[0]
    inside = wide.reachable[0] & (np.hypot(pts[..., 0], pts[..., 2]) < free)
    assert inside.sum() > 1000 and np.all(wide.amplification.length[0][inside] <= 15.0)
    assert sl["amplification_max_mm_per_mm"] > 15.0 > sl["amplification_median_mm_per_mm"]


def test_slice_without_singular_points(paper):
    ws = workspace_map(paper, "plane=xz,y_mm=-500,x_mm=-100:100:11,z_mm=-100:100:11")
    sl = ws.summary()["slices"][0]
    assert sl["near_singular"] == 0 and sl["near_singular_region"] is None
    assert sl["amplification_free_axis_distance_mm"] is None and sl["singular_locus"] is None
    assert len(ws.singular_locus(0)) == 0


def test_amplification_map_figure(wide):
    import matplotlib.pyplot as plt
    from matplotlib.contour import ContourSet
    from matplotlib.figure import Figure

    from deltacomp.plotting import plot_amplification_map

    fig = plot_amplification_map(wide)
    assert isinstance(fig, Figure)
    ax = fig.get_axes()[0]
    assert ax.get_xlabel() == "x (mm)" and ax.get_ylabel() == "z (mm)"
    assert "mm/mm" in fig.get_axes()[1].get_ylabel()  # the colour bar
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "type-II singularity" in labels and any("> 15 mm/mm" in t for t in labels)
    # the red contour is the zero of parallel_signed, near the sphere's circle
    sets = [c for c in ax.collections if isinstance(c, ContourSet)]
    zero = [c for c in sets if list(c.levels) == [0.0]]
    assert len(zero) == 1
    v = np.concatenate([p.vertices for p in zero[0].get_paths() if len(p.vertices)])
    assert np.all(np.abs(np.hypot(v[:, 0], v[:, 1]) - CIRCLE_500) < 10.0)
    assert any(list(c.levels) == [15.0] for c in sets)
    plt.close(fig)
    fig, ax = plt.subplots()
    assert plot_amplification_map(wide, ax=ax) is fig
    plt.close(fig)
