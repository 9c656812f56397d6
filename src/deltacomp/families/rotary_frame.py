"""The drawing of the rotary Delta's frame (the paper's section 2): used by
:meth:`deltacomp.families.rotary.RotaryDelta.plot_frame` and re-exported by
:mod:`deltacomp.plotting` (a module of its own so that the family needs no other figure code)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..geometry import DeltaRobot
from ..kinematics import elbow_centres

__all__ = ["plot_frame"]


def _axes3d(ax=None):
    import matplotlib.pyplot as plt

    if ax is None:
        fig = plt.figure(figsize=(7, 6))
        ax = fig.add_subplot(projection="3d")
    return ax.figure, ax


def plot_frame(robot: DeltaRobot | None = None, point: ArrayLike = (0.0, -500.0, 0.0), ax=None):
    """The paper's frame and the robot at ``point`` (mm): base O-XYZ with Y up, joints A_i,
    elbows B_i, platform joints C_i and the tool, chains labelled with alpha_i.

    Drawn with the paper's axes: matplotlib's vertical axis shows Y, and the Z axis is reversed
    on screen so that the drawn frame stays right-handed.
    """
    robot = robot or DeltaRobot.paper()
    fig, ax = _axes3d(ax)
    T = np.asarray(point, dtype=float)
    ch = robot.chains()
    theta = robot.inverse(T)
    S = elbow_centres(theta, ch)  # sphere centres in tool coordinates
    ca, sa = np.cos(ch.alpha), np.sin(ch.alpha)
    dirs = np.stack([ca, np.zeros(3), -sa], axis=-1)  # chain directions in the XZ plane
    A = ch.r1[:, None] * dirs
    B = S + ch.r2[:, None] * dirs + np.array([0.0, ch.D[0], 0.0])
    P = T + np.array([0.0, ch.D[0], 0.0])
    C = P + ch.r2[:, None] * dirs

    def line(p, q, **kw):
        # plot (x, z, y): matplotlib's third axis is vertical, the paper's Y is up
        ax.plot([p[0], q[0]], [p[2], q[2]], [p[1], q[1]], **kw)

    for i in range(3):
        line(A[i], A[(i + 1) % 3], color="0.4", lw=2)
        line(C[i], C[(i + 1) % 3], color="0.4", lw=1.5)
        line(A[i], B[i], color="tab:blue", lw=3)
        line(B[i], C[i], color="tab:orange", lw=2)
        ax.text(A[i][0] * 1.15, A[i][2] * 1.15, A[i][1] + 15,
                f"A{i + 1}  (α{i + 1}={np.degrees(robot.alpha[i]):.0f}°)", fontsize=8)
        ax.text(*(B[i][[0, 2, 1]] + [5, 5, 5]), f"B{i + 1}", fontsize=8)
    L = 250.0
    for vec, name, col in (((L, 0, 0), "X", "r"), ((0, L, 0), "Y", "g"), ((0, 0, L), "Z", "b")):
        line(np.zeros(3), np.array(vec), color=col, lw=1.5)
        ax.text(vec[0] * 1.08, vec[2] * 1.08, vec[1] * 1.08, name, color=col, fontsize=11)
    ax.text(0, 0, 15, "O", fontsize=10)
    ax.scatter([T[0]], [T[2]], [T[1]], color="k", s=20)
    ax.text(T[0] + 10, T[2], T[1] - 30, f"tool T ({T[0]:.0f}, {T[1]:.0f}, {T[2]:.0f}) mm", fontsize=8)
    ax.set_xlabel("X (mm)")
    ax.set_ylabel("Z (mm)")
    ax.set_zlabel("Y (mm, up)")
    ax.invert_yaxis()  # (X, Z, Y) with Z reversed keeps the frame right-handed on screen
    ax.set_box_aspect((1, 1, 1.2))
    ax.view_init(elev=18, azim=-60)
    ax.set_title("deltacomp frame (Shang et al. 2019): origin at the fixed platform centre,\n"
                 "X toward A1, Y up, chain i rotated about Y by α_i", fontsize=9)
    return fig
