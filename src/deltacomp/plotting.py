"""Figures (matplotlib). Every function takes an optional ``ax``, returns the Figure, and never
calls ``show()``; the CLI saves figures with the Agg backend, so no display is needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .geometry import DeltaRobot
from .kinematics import elbow_centres

__all__ = ["plot_frame", "save_figure", "plot_calibration"]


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


def save_figure(fig, path: str | Path, *, svg: bool = True) -> list[Path]:
    """Save ``fig`` to ``path`` (its suffix decides the format) and, with ``svg``, a ``.svg``
    beside a ``.png``. Returns the files written."""
    p = Path(path)
    fig.savefig(p, dpi=120, bbox_inches="tight")
    out = [p]
    if svg and p.suffix.lower() == ".png":
        q = p.with_suffix(".svg")
        fig.savefig(q, bbox_inches="tight")
        out.append(q)
    return out


# --------------------------------------------------------------------------- calibration (issue 5)
def plot_calibration(result, fig=None):
    """Residuals of a :class:`~deltacomp.calibration.CalibrationResult` before and after the fit,
    per measurement row (log scale, outliers circled), and the singular values of the scaled
    identification Jacobian with the rank tolerance. Returns the Figure."""
    import matplotlib.pyplot as plt

    if fig is None:
        fig = plt.figure(figsize=(10, 4.2))
    ax1, ax2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [2, 1]})
    before = np.concatenate([np.linalg.norm(result.before_position_residuals_mm, axis=-1),
                             np.abs(result.before_distance_residuals_mm)])
    after = np.concatenate([np.linalg.norm(result.position_residuals_mm, axis=-1),
                            np.abs(result.distance_residuals_mm)])
    rows = np.arange(1, len(after) + 1)
    floor = 1e-6
    ax1.semilogy(rows, np.maximum(before, floor), "o", ms=3, color="tab:red", label="before (start robot)")
    ax1.semilogy(rows, np.maximum(after, floor), "o", ms=3, color="tab:blue", label="after calibration")
    n_pos = len(result.position_residuals_mm)
    for o in result.outliers:
        k = o.index + (n_pos if o.kind == "distance" else 0)
        ax1.semilogy([k + 1], [max(after[k], floor)], "o", ms=10, mfc="none", color="k")
    if result.outliers:
        ax1.plot([], [], "o", ms=10, mfc="none", color="k", label="outlier rows")
    if n_pos and len(after) > n_pos:
        ax1.axvline(n_pos + 0.5, color="0.6", lw=0.8)
    ax1.set_xlabel("measurement row (positions, then distances)")
    ax1.set_ylabel("|predicted - measured| (mm)")
    ax1.set_title("residual per row", fontsize=10)
    ax1.legend(fontsize=8)
    idf = result.identifiability
    sv = idf.singular_values
    top = sv[0] if sv.size and sv[0] > 0 else 1.0
    k = np.arange(1, sv.size + 1)
    ax2.semilogy(k, np.maximum(sv / top, 1e-18), "s-", ms=3)
    ax2.axhline(idf.rtol, color="tab:red", lw=0.8, ls="--", label=f"rank tolerance {idf.rtol:g}")
    ax2.set_xlabel("index")
    ax2.set_ylabel("singular value / largest")
    ax2.set_title(f"scaled Jacobian: rank {idf.rank} of {len(idf.names)}, "
                  f"cond {idf.condition_number:.3g}", fontsize=10)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig
