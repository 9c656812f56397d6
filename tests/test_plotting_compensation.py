"""Figures of the compensation (paper Figs. 9-11): they draw what they are given."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.figure import Figure

import deltacomp as dc
from deltacomp.plotting import plot_displacement, plot_driving_angles, plot_trajectory_3d, save_figure


@pytest.fixture
def path():
    t = dc.paper_times(0.5)
    return t, dc.paper_trajectory(t)


def test_driving_angles_in_degrees(path, tmp_path):
    t, p = path
    before = dc.DeltaRobot.paper().inverse(p)
    after = dc.DeltaRobot.paper_table2().inverse(p)
    fig = plot_driving_angles(t, before, {"direct": after},
                              markers={"published": ([0.0, 3.0], [38.0, 57.4])}, fig=Figure())
    axes = fig.get_axes()
    assert len(axes) == 3
    for i, ax in enumerate(axes):
        lines = ax.get_lines()
        assert len(lines) == 3 and "deg" in ax.get_ylabel()
        assert np.allclose(lines[0].get_ydata(), np.degrees(before[:, i]))
        assert np.allclose(lines[1].get_ydata(), np.degrees(after[:, i]))
        assert np.allclose(lines[2].get_ydata(), [38.0, 57.4])
    assert [f.suffix for f in save_figure(fig, tmp_path / "f9.png")] == [".png", ".svg"]


def test_displacement_rows(path):
    t, p = path
    moved = p + np.array([1.0, -2.0, 0.5])
    fig = plot_displacement(t, p, {"moved": moved}, markers={"pub": (t[:2], moved[:2])})
    axes = fig.get_axes()
    assert len(axes) == 6
    # bottom row: the curve minus the ideal
    for q in range(3):
        lines = axes[3 + q].get_lines()
        assert np.allclose(lines[1].get_ydata(), moved[:, q] - p[:, q])
        assert np.allclose(lines[2].get_ydata(), (moved - p)[:2, q])
        assert np.allclose(axes[q].get_lines()[1].get_ydata(), moved[:, q])


def test_trajectory_3d(path):
    t, p = path
    fig = plot_trajectory_3d(p, {"a": p + 1.0}, markers={"m": p[:3]})
    ax = fig.get_axes()[0]
    assert ax.name == "3d" and len(ax.get_lines()) == 2
    x, z, y = ax.get_lines()[1].get_data_3d()
    assert np.allclose(y, p[:, 1] + 1.0)  # the vertical axis shows Y


def test_shapes_are_checked(path):
    t, p = path
    with pytest.raises(dc.DeltaCompError, match=r"expected shape \(7, 3\)"):
        plot_driving_angles(t, p, {"bad": p[:3]})
    with pytest.raises(dc.DeltaCompError, match=r"curves\['bad'\]"):
        plot_displacement(t, p, {"bad": p[:, :2]})
