"""The drawing of the linear Delta's frame (Delta 3D printers): used by
:meth:`deltacomp.families.linear.LinearDelta.plot_frame`.

Drawn in the printer frame of :mod:`deltacomp.linear.kinematics` (Klipper's: origin at the bed
centre, Z up, tower ``i`` at the azimuth ``t_i``): the bed plane ``z = 0``, each tower's carriage
pivot line (from the bed to the top of the carriage travel), the carriages at the commanded
positions that put the tool at the point, the rods to the effector's pivot centre and the tool.
The geometry is the model's (the pivot lines are the virtual ones at ``delta_radius`` from the
centre, the rods of a pair one line), with the robot's errors (tilted towers, offsets).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..linear import kinematics as lk

__all__ = ["plot_frame"]

#: Tower names of the towers 1-3 (Klipper's stepper_a, _b, _c).
TOWER_NAMES = ("A", "B", "C")


def plot_frame(robot, point: ArrayLike = (0.0, 50.0, 0.0), ax=None):
    """The printer frame and the linear Delta ``robot`` with its tool at ``point``.

    Parameters
    ----------
    robot : LinearDeltaRobot
        Drawn with its errors (its actual towers and rods).
    point : array_like, (3,), mm
        The tool position, in the library's internal (Y-up) frame, as every library function
        takes points (``robot.to_paper(machine_point)`` for a point of the robot file's frame);
        default: 50 mm above the bed centre.
    ax : matplotlib 3-D Axes, optional
        Drawn into; a new figure by default.

    Returns
    -------
    matplotlib.figure.Figure
        Axes ``X (mm)``, ``Y (mm)``, ``Z (mm, up)`` of the printer frame.

    Raises
    ------
    UnreachableError
        If the robot cannot put its tool at ``point``.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        fig = plt.figure(figsize=(7, 6))
        ax = fig.add_subplot(projection="3d")
    fig = ax.figure
    T_int = np.asarray(point, dtype=float)
    s = robot.inverse(T_int)  # commanded carriage positions (raises if unreachable)
    ch = robot.chains()
    base, er, _et, n, nn = lk.tower_frames(ch)
    d = n / nn[:, None]
    S = base + (s + ch.carriage)[:, None] * d  # carriage pivots, printer frame
    T = lk.to_printer(T_int[None])[0]
    E = T - np.array([ch.tool_x[0], ch.tool_y[0], ch.tool_z[0]])  # effector pivot centre
    top = np.where(np.isfinite(ch.endstop), ch.endstop, np.max(s) + 0.25 * robot.arm_length)
    R = robot.delta_radius

    def line(p, q, **kw):
        ax.plot([p[0], q[0]], [p[1], q[1]], [p[2], q[2]], **kw)

    # the bed plane z = 0: a circle of the delta radius
    phi = np.linspace(0.0, 2.0 * np.pi, 121)
    ax.plot(R * np.cos(phi), R * np.sin(phi), np.zeros_like(phi), color="0.6", lw=1)
    ax.text(R * np.cos(np.radians(250.0)), R * np.sin(np.radians(250.0)), 0.0, "bed z = 0",
            fontsize=8, color="0.4")
    for i in range(3):
        line(base[i], base[i] + (top[i] + ch.carriage[i]) * d[i], color="0.35", lw=3)
        line(S[i], E, color="tab:orange", lw=2)
        ax.scatter(*S[i], color="tab:blue", s=40, marker="s")
        ang = np.degrees(ch.angle[i])
        # at the tower's top: at its foot the labels met the tool's and the axes' (looked at)
        ax.text(*(base[i] + (top[i] + ch.carriage[i] + 12.0) * d[i]),
                f"tower {TOWER_NAMES[i]} ({ang:.0f}°)", fontsize=8, ha="center")
        ax.text(*(S[i] + [6.0, 6.0, 6.0]), f"s{i + 1} = {s[i]:.1f} mm", fontsize=7)
    L = 0.6 * R
    for vec, name, col in (((L, 0, 0), "X", "r"), ((0, L, 0), "Y", "g"), ((0, 0, L), "Z", "b")):
        line(np.zeros(3), np.array(vec, dtype=float), color=col, lw=1.5)
        ax.text(vec[0] * 1.1, vec[1] * 1.1, vec[2] * 1.1, name, color=col, fontsize=11)
    ax.text(0.0, 0.0, -15.0, "O", fontsize=10)
    ax.scatter(*T, color="k", s=20)
    Tm = robot.to_machine(T_int)
    ax.text(T[0] - 8.0, T[1], T[2] - 20.0,
            f"tool ({Tm[0]:.0f}, {Tm[1]:.0f}, {Tm[2]:.0f}) mm", fontsize=8, ha="right")
    ax.set_xlabel("X (mm)")
    ax.set_ylabel("Y (mm)")
    ax.set_zlabel("Z (mm, up)")
    span = max(R * 1.25, float(np.max(top)) / 2.0)
    ax.set_xlim(-span, span)
    ax.set_ylim(-span, span)
    ax.set_zlim(-20.0, float(np.max(top)) + 20.0)
    ax.set_box_aspect((1, 1, (float(np.max(top)) + 40.0) / (2.0 * span)))
    ax.view_init(elev=18, azim=-60)
    ax.set_title("deltacomp linear Delta (printer frame): origin at the bed centre, Z up,\n"
                 "towers A, B, C at their angles, carriages s_i above the bed, rods to the effector",
                 fontsize=9)
    return fig
