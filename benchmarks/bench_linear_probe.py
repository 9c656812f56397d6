"""Probe calibration of linear Delta printers: RepRapFirmware and Klipper against deltacomp (issue 13, item 5).

``--printers`` simulated linear-Delta printers (default 50, fixed ``--seed``): delta radius uniform
100..150 mm, rods uniform 215..300 mm (a pair is redrawn when its bed radius, below, would be under
half the delta radius: a printer nobody builds), towers at 210/330/90 deg. Errors, uniform: endstops
+-2 mm, tower radius +-1 mm, tower angle +-0.5 deg, rod length (both rods of a tower) +-0.3 mm, tower
tilt +-0.2 deg radially and +-0.2 deg tangentially, per tower; the bed is flat and level at z = 0;
the probe triggers with a gaussian height error of 0.01 mm. Bed (printable) radius
``b = min(0.8 R, 0.85 L - R)`` (the rod of the farthest tower at most ~58 deg from vertical).

Probe rows are what the firmware records: the commanded XY and the trigger height the firmware
computes with its own, nominal model from the carriage positions at trigger (the simulation lowers
the commanded z at that XY until the ACTUAL tool, the true robot driven by the nominal model's
inverse, is at the probe's trigger height above the bed).

Patterns (XY, machine frame: x right, y back, origin at the bed centre):
  RRF  RepRapFirmware's G32 default bed.g as its configuration tool writes it for a delta: "probe
       the bed at 6 peripheral and 6 halfway points" plus the centre, 13 points, at the probe radius
       b and b/2, at angles 90, 30, -30, -90, -150, 150 deg (in line with and opposite each tower)
       (bed.g from the RepRapFirmware Configuration Tool: https://pastebin.com/iVQz7HPY; the Escher3D
       calculator's "13 points, 6 factors" layout is the same: https://pastebin.com/YNShMmaZ; Duet3D,
       "Calibrating a delta printer": https://duet3d.dozuki.com/Wiki/Calibrating_a_delta_printer).
  Klipper  DELTA_CALIBRATE's default: the centre and six points at angles 90 + 60 i deg and distances
       b * (.95, .90, .85, .70, .75, .80), ``[delta_calibrate] radius = b`` (Klipper's docs/Delta_Calibrate.md
       and klippy/extras/delta_calibrate.py).

Fits (the firmware methods are written here from their published descriptions, on the linear-Delta
kinematics of this file, not deltacomp's):
  RRF 6/7/9  RepRapFirmware's least squares (dc42, "Autocalibration algorithm", Duet3D forum): the
       height error at each point is differentiated numerically with respect to each factor (bump
       +-0.1 up and down), the normal equations are solved, and a second iteration follows (delta
       geometry is not linear). Factors: 3 endstop corrections, delta radius, the X and Y towers'
       angle corrections (6); + diagonal rod length (7); + two bed-tilt factors (9). 9 factors are
       not fitted on 7 rows (the firmware needs at least as many points as factors).
  Klipper 6  DELTA_CALIBRATE: coordinate descent (Klipper's mathutil.coordinate_descent: each parameter
       in turn stepped by +-dp, start 1 in the config's units (mm, deg), a step that lowers the sum of
       squared height errors is kept and dp grows by 1.1, else dp shrinks by 0.9; until sum(dp) <
       1e-5 or 10000 rounds) over Klipper's linear-delta parameters: radius, angle_a, angle_b,
       endstop_a..c (6; the carriage height at an endstop is position_endstop + sqrt(arm^2 - radius^2),
       as in Klipper's DeltaCalibration). Klipper fits the arms (9) only with DELTA_ANALYZE distance
       measurements (the "distances" table).
  deltacomp  ``deltacomp.calibration.calibrate`` of a LinearDeltaRobot from the probe rows (the
       carriage positions at trigger), its default (automatic base set) choice of parameters; on
       rows too few for that base set (Klipper's 7) capped to the rows' equations less
       ``--capped-dof`` (default deltacomp's, 1), the parameters the rows see best.
  deltacomp level bed  the same with ``ProbeSetup(level=True)`` (``deltacomp printer --level-bed``):
       the bed's tilts held at 0, its height fitted, as Klipper assumes.

Error left (true robot driven by the fitted model's inverse): height error = the actual tool's z at
commanded z = 0 over a grid of the bed disc (pitch b/20); 3-D error = |actual - commanded| over the
cylinder of the bed radius, z 0..100 mm (pitch b/8, 10 mm in z); 3-D* = the 3-D RMS after removing
the best XY translation and turn about z (what setting the origin and orientation removes and what
no probe sees). Medians over the printers; time = the fits' wall time over all printers.

    PYTHONPATH=src python benchmarks/bench_linear_probe.py [--printers 50] [--quick] [--seed 0]
        [--methods rrf,klipper,deltacomp] [--capped-dof 1]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402

TOWER_DEG = np.array([210.0, 330.0, 90.0])
NOISE_MM = 0.01
CALIPER_MM = 0.02
HEIGHT_MM = 100.0
KLIPPER_SCATTER = (0.95, 0.90, 0.85, 0.70, 0.75, 0.80)
#: The uniform error half-ranges of the simulated printers (mm, deg).
ERRORS = {"endstop_mm": 2.0, "radius_mm": 1.0, "angle_deg": 0.5, "arm_mm": 0.3, "tilt_deg": 0.2}


# ---------------------------------------------------------------------------------------------
# Linear-Delta kinematics (independent of deltacomp): a batch of B printers, machine frame, Z up.
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Towers:
    """B linear-Delta printers (or B models of one), mm and rad.

    Attributes
    ----------
    radius : (B, 3) horizontal distance of each tower's carriage-pivot line from the effector
        centre's line (the delta radius, per tower), at z = 0.
    angle : (B, 3) tower angles, rad.
    arm : (B, 3) rod lengths.
    endstop : (B, 3) the actual carriage position minus the commanded one, along the tower.
    tilt_radial, tilt_tangential : (B, 3) rad; the tower's top leans toward the centre / counter-
        clockwise by tan() per mm of height.
    """

    radius: np.ndarray
    angle: np.ndarray
    arm: np.ndarray
    endstop: np.ndarray
    tilt_radial: np.ndarray
    tilt_tangential: np.ndarray

    @classmethod
    def of(cls, radius, arm) -> "Towers":
        """Nominal printers: delta radius and rod length (B,) mm, default tower angles, no errors."""
        radius = np.atleast_1d(np.asarray(radius, float))
        arm = np.broadcast_to(np.asarray(arm, float), radius.shape)
        zero = np.zeros(radius.shape + (3,))
        return cls(np.repeat(radius[:, None], 3, 1), np.broadcast_to(np.radians(TOWER_DEG), zero.shape).copy(),
                   np.repeat(arm[:, None], 3, 1), zero, zero.copy(), zero.copy())

    @property
    def n(self) -> int:
        return self.radius.shape[0]

    def frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Each tower's carriage-pivot line: its point at z = 0 (B, 3, 3) and unit direction (B, 3, 3)."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        zero, one = np.zeros_like(c), np.ones_like(c)
        base = self.radius[..., None] * np.stack([c, s, zero], -1)
        d = np.stack([c * -np.tan(self.tilt_radial) - s * np.tan(self.tilt_tangential),
                      s * -np.tan(self.tilt_radial) + c * np.tan(self.tilt_tangential), one], -1)
        return base, d / np.linalg.norm(d, axis=-1, keepdims=True)


def inverse(t: Towers, p: np.ndarray) -> np.ndarray:
    """Commanded carriage positions (B, M, 3) mm putting the tool at ``p (B, M, 3)``; NaN if unreachable.

    Tower i's carriage pivot is ``base_i + (s_i + endstop_i) d_i``; the rod closes the loop
    ``|p - pivot_i| = arm_i`` with the carriage above the effector: the larger root of the quadratic.
    """
    base, d = t.frames()
    q = p[:, :, None, :] - base[:, None]                     # (B, M, 3 towers, 3)
    qd = np.einsum("bmtk,btk->bmt", q, d)
    disc = qd**2 - np.einsum("bmtk,bmtk->bmt", q, q) + t.arm[:, None] ** 2
    with np.errstate(invalid="ignore"):
        return qd + np.sqrt(disc) - t.endstop[:, None]


def forward(t: Towers, s: np.ndarray) -> np.ndarray:
    """The tool point (B, M, 3) mm for carriage positions ``s (B, M, 3)``: the intersection of the
    three rod spheres below the carriages (closed-form trilateration); NaN where they do not meet."""
    base, d = t.frames()
    c = base[:, None] + (s + t.endstop[:, None])[..., None] * d[:, None]   # (B, M, 3, 3) sphere centres
    r2 = t.arm[:, None] ** 2                                              # (B, 1, 3)
    c1, c2, c3 = c[..., 0, :], c[..., 1, :], c[..., 2, :]
    u = c2 - c1
    dist = np.linalg.norm(u, axis=-1)
    ex = u / dist[..., None]
    w = c3 - c1
    i = np.einsum("...k,...k->...", ex, w)
    ey = w - i[..., None] * ex
    j = np.linalg.norm(ey, axis=-1)
    ey = ey / j[..., None]
    ez = np.cross(ex, ey)
    x = (r2[..., 0] - r2[..., 1] + dist**2) / (2 * dist)
    y = (r2[..., 0] - r2[..., 2] + i**2 + j**2) / (2 * j) - i * x / j
    with np.errstate(invalid="ignore"):
        h = np.sqrt(r2[..., 0] - x**2 - y**2)
    # the effector hangs below the carriages: the root with the lower machine z
    h = np.where(ez[..., 2:3] > 0, -h[..., None], h[..., None])
    return c1 + x[..., None] * ex + y[..., None] * ey + h * ez


# ---------------------------------------------------------------------------------------------
# The printers and their probe rows
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Printers:
    """B simulated printers: the firmware's nominal model, the true robot, the bed radius (B,) mm."""

    nominal: Towers
    true: Towers
    bed_radius: np.ndarray


def bed_radius(radius, arm):
    return np.minimum(0.8 * radius, 0.85 * arm - radius)


def sample_printers(n: int, rng: np.random.Generator, errors: dict | None = None) -> Printers:
    """``n`` printers with uniform geometry and errors (``errors``: half-ranges, default :data:`ERRORS`)."""
    e = dict(ERRORS if errors is None else errors)
    radius, arm = np.empty(n), np.empty(n)
    k = 0
    while k < n:
        r, a = rng.uniform(100.0, 150.0), rng.uniform(215.0, 300.0)
        if bed_radius(r, a) >= 0.5 * r:
            radius[k], arm[k] = r, a
            k += 1
    nominal = Towers.of(radius, arm)

    def u(half, scale=1.0):
        return rng.uniform(-half, half, (n, 3)) * scale

    true = Towers(radius[:, None] + u(e.get("radius_mm", 0.0)),
                  np.radians(TOWER_DEG) + u(e.get("angle_deg", 0.0), math.pi / 180),
                  arm[:, None] + u(e.get("arm_mm", 0.0)), u(e.get("endstop_mm", 0.0)),
                  u(e.get("tilt_deg", 0.0), math.pi / 180), u(e.get("tilt_deg", 0.0), math.pi / 180))
    return Printers(nominal, true, bed_radius(radius, arm))


def rrf_points(b: np.ndarray) -> np.ndarray:
    """RepRapFirmware's default delta bed.g: 6 peripheral (radius b), 6 halfway (b/2), the centre: (B, 13, 2)."""
    ang = np.radians(90.0 - 60.0 * np.arange(6))
    ring = np.stack([np.cos(ang), np.sin(ang)], -1)
    unit = np.concatenate([ring, 0.5 * ring, np.zeros((1, 2))])
    return b[:, None, None] * unit[None]


def klipper_points(b: np.ndarray) -> np.ndarray:
    """Klipper's DELTA_CALIBRATE default: the centre and 6 points at 90 + 60 i deg, b * scatter: (B, 7, 2)."""
    ang = np.radians(90.0 + 60.0 * np.arange(6))
    ring = np.stack([np.cos(ang), np.sin(ang)], -1) * np.array(KLIPPER_SCATTER)[:, None]
    return b[:, None, None] * np.concatenate([np.zeros((1, 2)), ring])[None]


def simulate_probe(pr: Printers, xy: np.ndarray, noise_mm: float, rng: np.random.Generator):
    """Probe rows at ``xy (B, N, 2)``: the carriage positions at trigger (B, N, 3) and the trigger
    height the firmware reports (B, N) (its nominal model's z). The actual tool is at the probe's
    trigger height (0 + gaussian noise) above the bed z = 0."""
    trigger = rng.normal(0.0, noise_mm, xy.shape[:2]) if noise_mm > 0 else np.zeros(xy.shape[:2])
    z = np.zeros(xy.shape[:2])

    def actual_z(z):
        s = inverse(pr.nominal, np.concatenate([xy, z[..., None]], -1))
        return forward(pr.true, s)[..., 2], s

    f0, _ = actual_z(z)
    z1 = z - (f0 - trigger)
    for _ in range(20):  # secant on the commanded z: the actual z is ~1:1 with it
        f1, s = actual_z(z1)
        if np.max(np.abs(f1 - trigger)) < 1e-11:
            break
        slope = np.where(np.abs(z1 - z) > 1e-14, (f1 - f0) / np.where(z1 == z, 1.0, z1 - z), 1.0)
        z, f0, z1 = z1, f1, z1 - (f1 - trigger) / slope
    _, s = actual_z(z1)
    return s, z1


# ---------------------------------------------------------------------------------------------
# RepRapFirmware's least squares
# ---------------------------------------------------------------------------------------------
RRF_FACTORS = ("endstop_x_mm", "endstop_y_mm", "endstop_z_mm", "delta_radius_mm", "angle_x_deg", "angle_y_deg",
               "rod_mm", "tilt_x_pct", "tilt_y_pct")
RRF_BUMP = 0.1


def rrf_model(nominal: Towers, f: np.ndarray) -> tuple[Towers, np.ndarray]:
    """The firmware's model for factors ``f (B, k)`` (k = 6, 7 or 9) and its bed-tilt slopes (B, 2)."""
    b, k = f.shape
    full = np.zeros((b, 9))
    full[:, :k] = f
    ang = nominal.angle + np.radians(np.stack([full[:, 4], full[:, 5], np.zeros(b)], -1))
    model = replace(nominal, radius=nominal.radius + full[:, 3:4], angle=ang, arm=nominal.arm + full[:, 6:7],
                    endstop=nominal.endstop + full[:, :3])
    return model, full[:, 7:9] / 100.0


def _heights(model: Towers, slope: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The probe's height error of each row under a model: its z less its bed plane's (B, N)."""
    p = forward(model, s)
    return p[..., 2] - np.einsum("bnk,bk->bn", p[..., :2], slope)


def rrf_calibrate(nominal: Towers, s: np.ndarray, n_factors: int, iterations: int = 2) -> tuple[Towers, np.ndarray]:
    """RepRapFirmware's n-factor calibration of each printer from its probe rows ``s (B, N, 3)``."""
    f = np.zeros((nominal.n, n_factors))
    for _ in range(iterations):
        r = _heights(*rrf_model(nominal, f), s)
        jac = np.empty(r.shape + (n_factors,))
        for k in range(n_factors):
            step = np.zeros(n_factors)
            step[k] = RRF_BUMP
            jac[..., k] = (_heights(*rrf_model(nominal, f + step), s)
                           - _heights(*rrf_model(nominal, f - step), s)) / (2 * RRF_BUMP)
        jtj = np.einsum("bnk,bnl->bkl", jac, jac)
        f = f + np.linalg.solve(jtj, -np.einsum("bnk,bn->bk", jac, r)[..., None])[..., 0]
    return rrf_model(nominal, f)


# ---------------------------------------------------------------------------------------------
# Klipper's coordinate descent
# ---------------------------------------------------------------------------------------------
KLIPPER_ENDSTOP_MM = 300.0  # nominal position_endstop: only differences from it matter


def klipper_model(nominal: Towers, q: np.ndarray) -> Towers:
    """Klipper's model for q = [radius, angle_a, angle_b, endstop_a..c (position_endstop), arm_a..c]
    (B, 6 or 9) in its config units: the commanded carriage is the stable position (distance below
    the endstop) subtracted from the new absolute endstop, position_endstop + sqrt(arm^2 - radius^2)."""
    b = nominal.n
    radius = q[:, 0:1]
    arm = q[:, 6:9] if q.shape[1] > 6 else nominal.arm
    ang = np.radians(np.stack([q[:, 1], q[:, 2], np.full(b, TOWER_DEG[2])], -1))
    abs0 = KLIPPER_ENDSTOP_MM + np.sqrt(nominal.arm**2 - nominal.radius**2)
    with np.errstate(invalid="ignore"):
        abs1 = q[:, 3:6] + np.sqrt(arm**2 - radius**2)
    return replace(nominal, radius=np.broadcast_to(radius, (b, 3)).copy(), angle=ang,
                   arm=np.broadcast_to(arm, (b, 3)).copy(), endstop=nominal.endstop + abs1 - abs0)


def klipper_start(nominal: Towers, n_params: int) -> np.ndarray:
    q = np.concatenate([nominal.radius[:, :1], np.degrees(nominal.angle[:, :2]),
                        np.full((nominal.n, 3), KLIPPER_ENDSTOP_MM), nominal.arm], axis=1)
    return q[:, :n_params]


def klipper_calibrate(nominal: Towers, s: np.ndarray, n_params: int = 6, distances=None,
                      max_rounds: int = 10000) -> tuple[Towers, np.ndarray, np.ndarray]:
    """Klipper's DELTA_CALIBRATE (6 parameters) or, with ``distances = (sA, sB, d)`` ((B, K, 3),
    (B, K, 3), (B, K)), DELTA_ANALYZE's extended fit (9, + the arms; heights weighted by
    K / (0.5 N) as Klipper does). Returns the model, the zero bed slopes and the rounds per printer."""
    z_weight = 1.0 if distances is None else distances[2].shape[1] / (0.5 * s.shape[1])

    def err(q):
        m = klipper_model(nominal, q)
        e = z_weight * np.sum(forward(m, s)[..., 2] ** 2, axis=-1)
        if distances is not None:
            sa, sb, dist = distances
            e = e + np.sum((np.linalg.norm(forward(m, sa) - forward(m, sb), axis=-1) - dist) ** 2, axis=-1)
        return np.where(np.isfinite(e), e, np.inf)

    q = klipper_start(nominal, n_params)
    dp = np.ones_like(q)
    best = err(q)
    rounds = np.zeros(nominal.n, dtype=int)
    active = np.ones(nominal.n, dtype=bool)
    while active.any():
        rounds += active
        for k in range(n_params):
            orig = q[:, k].copy()
            trial = q.copy()
            trial[:, k] = orig + dp[:, k]
            e = err(trial)
            up = active & (e < best)
            trial[:, k] = orig - dp[:, k]
            e2 = err(trial)
            down = active & ~up & (e2 < best)
            q[:, k] = np.where(up, orig + dp[:, k], np.where(down, orig - dp[:, k], orig))
            best = np.where(up, e, np.where(down, e2, best))
            dp[:, k] = np.where(up | down, dp[:, k] * 1.1, np.where(active, dp[:, k] * 0.9, dp[:, k]))
        active = active & (dp.sum(axis=1) > 1e-5) & (rounds < max_rounds)
    return klipper_model(nominal, q), np.zeros((nominal.n, 2)), rounds


# ---------------------------------------------------------------------------------------------
# Error left by a fitted model
# ---------------------------------------------------------------------------------------------
def unit_disc(pitch: float) -> np.ndarray:
    g = np.arange(-1.0, 1.0 + 1e-9, pitch)
    X, Y = np.meshgrid(g, g)
    keep = np.hypot(X, Y) <= 1.0 + 1e-9
    return np.stack([X[keep], Y[keep]], -1)


def bed_grid(b: np.ndarray, pitch: float = 0.05) -> np.ndarray:
    return b[:, None, None] * unit_disc(pitch)[None]


def volume_grid(b: np.ndarray, pitch: float = 0.125, height: float = HEIGHT_MM, dz: float = 10.0) -> np.ndarray:
    xy = unit_disc(pitch)
    zs = np.arange(0.0, height + 1e-9, dz)
    unit = np.concatenate([np.concatenate([xy, np.full((len(xy), 1), z)], 1) for z in zs])
    return unit[None] * np.array([1.0, 1.0, 0.0])[None, None] * b[:, None, None] + unit[None] * np.array([0, 0, 1.0])


def rms_without_planar_motion(d: np.ndarray, p: np.ndarray) -> np.ndarray:
    """3-D RMS (B,) of errors ``d (B, M, 3)`` at ``p`` after removing the best XY translation and
    turn about z."""
    b, m, _ = d.shape
    zero, one = np.zeros((b, m)), np.ones((b, m))
    basis = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, one, zero], -1),
                      np.stack([-p[..., 1], p[..., 0], zero], -1)], -1).reshape(b, m * 3, 3)
    y = d.reshape(b, m * 3)
    coef = np.linalg.solve(np.einsum("bik,bil->bkl", basis, basis), np.einsum("bik,bi->bk", basis, y)[..., None])
    r = y - np.einsum("bik,bk->bi", basis, coef[..., 0])
    return np.sqrt(np.sum(r**2, axis=1) / m)


def errors_left(command, slope: np.ndarray, true: Towers, b: np.ndarray) -> dict[str, np.ndarray]:
    """Height and 3-D errors (B,) left when ``command (B, M, 3) -> carriages`` (a fitted model's
    inverse) drives the true robot; the model's bed plane ``z = slope . xy`` is its z = 0."""
    def drive(p):
        cmd = p.copy()
        cmd[..., 2] += np.einsum("bmk,bk->bm", p[..., :2], slope)
        return forward(true, command(cmd))

    xy = bed_grid(b)
    bed = np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], -1)
    dh = drive(bed)[..., 2]
    vol = volume_grid(b)
    d = drive(vol) - vol
    d3 = np.linalg.norm(d, axis=-1)
    bottom, top = vol[0, :, 2] == 0.0, vol[0, :, 2] == vol[0, :, 2].max()
    return {"h_rms": np.sqrt(np.mean(dh**2, axis=1)), "h_max": np.max(np.abs(dh), axis=1),
            "v_rms": np.sqrt(np.mean(d3**2, axis=1)), "v_max": np.max(d3, axis=1),
            "v_star": rms_without_planar_motion(d, vol), "scale_pct": 100 * np.abs(xy_scale(d, vol)),
            # the same 3-D* in the bottom (z = 0) and top layers alone: what is left that varies with z
            "v_star_bed": rms_without_planar_motion(d[:, bottom], vol[:, bottom]),
            "v_star_top": rms_without_planar_motion(d[:, top], vol[:, top])}


def xy_scale(d: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The best uniform XY scale error (B,) (fraction) of errors ``d (B, M, 3)`` at the points ``p``
    (a grid symmetric about the z axis: translations and turns are orthogonal to it)."""
    return np.einsum("bmk,bmk->b", d[..., :2], p[..., :2]) / np.einsum("bmk,bmk->b", p[..., :2], p[..., :2])


def towers_command(model: Towers):
    return lambda p: inverse(model, p)


# ---------------------------------------------------------------------------------------------
# deltacomp
# ---------------------------------------------------------------------------------------------
def deltacomp_robots(pr: Printers):
    """The nominal LinearDeltaRobot of each printer (deltacomp's start robot)."""
    import deltacomp as dc

    # min_z below the bed: the fitted bed may sit a few mm under the model's z = 0 (Klipper's docs
    # likewise lower minimum_z_position during calibration)
    return [dc.LinearDeltaRobot(delta_radius=float(pr.nominal.radius[i, 0]), arm_length=float(pr.nominal.arm[i, 0]),
                                min_z=-20.0) for i in range(pr.nominal.n)]


def deltacomp_true(pr: Printers, i: int):
    """Printer ``i``'s true robot as a LinearDeltaRobot (errors relative to its nominal)."""
    import deltacomp as dc

    t, n = pr.true, pr.nominal
    return dc.LinearDeltaRobot(delta_radius=float(n.radius[i, 0]), arm_length=float(n.arm[i, 0])).with_errors(
        dradius=tuple(t.radius[i] - n.radius[i]), dangle=tuple(t.angle[i] - n.angle[i]),
        darm=tuple(t.arm[i] - n.arm[i]), dendstop=tuple(t.endstop[i]),
        tilt_radial=tuple(t.tilt_radial[i]), tilt_tangential=tuple(t.tilt_tangential[i]))


def deltacomp_probe_measurements(s_i: np.ndarray, distances=None, level: bool = False):
    """deltacomp Measurements of one printer's probe rows (carriage positions (N, 3) mm) and,
    optionally, distance rows ``(sA (K, 3), sB (K, 3), d (K,))``; ``level``: the bed assumed
    level (``ProbeSetup(level=True)``)."""
    from deltacomp import calibration as cal

    setup = cal.ProbeSetup.of(level=True) if level else None
    rows = [cal.measurement_kind("probe").rows(s_i, sigma=np.full(len(s_i), NOISE_MM), setup=setup)]
    if distances is not None:
        sa, sb, d = distances
        rows.append(cal.measurement_kind("distance").rows(sa, sb, values=d, sigma=np.full(len(d), CALIPER_MM)))
    return cal.Measurements.from_rows(*rows)


def deltacomp_calibrate(start, meas, **options):
    """Fit (``options``: of ``calibrate``); returns the result, its bed plane as a machine-frame
    slope (2,) and its height (mm)."""
    from deltacomp import calibration as cal

    res = cal.calibrate(start, meas, **options)
    est = {p.name: p.estimate for p in res.parameters}
    h = est.get("surface_bed_height", 0.0)
    tx, tz = est.get("surface_bed_tilt_x", 0.0), est.get("surface_bed_tilt_z", 0.0)
    # internal (Y-up) plane y = h + x tan(tx) + z tan(tz), internal z = -machine Y
    return res, np.array([math.tan(tx), -math.tan(tz)]), h


def deltacomp_fits(starts, rows_s: np.ndarray, distances=None, base_names=None, *, level: bool = False,
                   capped_dof: int | None = None) -> dict:
    """deltacomp's fit of every printer from its probe rows (B, N, 3) (and distance rows): its
    default choice of parameters (capped on too few rows: ``capped_dof``, None for deltacomp's
    default), or with distances, where that is refused, the fallbacks below (``base_names``: per
    printer, the robot parameters of its probe-only fit: that choice + one rod, ``darm_1``, the
    direction distances add, else that choice alone); ``level``: the bed assumed level. Returns
    the command function, the bed slopes (B, 2), the seconds, the printers that needed a fallback
    (and which), the first refusal, printer 0's fitted names and capped note, and every
    printer's fitted robot names."""
    from deltacomp.exceptions import DeltaCompError

    fitted, heights, slopes, fallback, names_all = [], [], [], {}, []
    refusal = names = capped = None
    extra = {} if capped_dof is None else {"capped_dof": capped_dof}
    t0 = time.perf_counter()
    for i, start in enumerate(starts):
        meas = deltacomp_probe_measurements(rows_s[i], None if distances is None else tuple(x[i] for x in distances),
                                            level)
        if distances is None:
            tries = [("default", extra)]
        else:
            tries = [("default", {}), ("probe-only choice + darm_1", {"fit": list(base_names[i]) + ["darm_1"]}),
                     ("probe-only choice", {"fit": list(base_names[i])})]
        for k, (label, opts) in enumerate(tries):
            try:
                res, slope, h = deltacomp_calibrate(start, meas, **opts)
                break
            except DeltaCompError as exc:
                if k == len(tries) - 1:
                    raise
                refusal = refusal or f"{type(exc).__name__}: {exc}"
        if label != "default":
            fallback[label] = fallback.get(label, 0) + 1
        names = names or ", ".join(res.fitted)
        capped = res.capped_note if capped is None else capped
        names_all.append([nm for nm in res.fitted if not nm.startswith("surface_")])
        fitted.append(res.robot)
        heights.append(h)
        slopes.append(slope)
    return {"command": deltacomp_command(fitted, heights), "slope": np.array(slopes),
            "seconds": time.perf_counter() - t0, "fallback": fallback, "refusal": refusal, "names": names,
            "names_all": names_all, "capped": capped}


def deltacomp_label(name: str, out: dict, n: int) -> str:
    if not out["fallback"]:
        return name
    what = "; ".join(f"{label} on {k} of {n}" for label, k in out["fallback"].items())
    return f"{name} (default refused: {what})"


def deltacomp_command(robots, heights):
    """A command function for B fitted deltacomp robots: machine points (B, M, 3) -> carriages."""
    def command(p):
        out = np.empty_like(p)
        for i, (rob, h) in enumerate(zip(robots, heights)):
            q = p[i].copy()
            q[:, 2] += h
            out[i] = np.asarray(rob.inverse(rob.to_paper(q), unreachable="nan"))
        return out
    return command


# ---------------------------------------------------------------------------------------------
# What no probe sees; distances
# ---------------------------------------------------------------------------------------------
def probe_jacobian(nominal: Towers, s: np.ndarray, n_factors: int = 7) -> np.ndarray:
    """d height / d RRF factor at the rows (B, N, k), central differences."""
    f = np.zeros((nominal.n, n_factors))
    jac = np.empty(s.shape[:2] + (n_factors,))
    for k in range(n_factors):
        step = np.zeros(n_factors)
        step[k] = RRF_BUMP
        jac[..., k] = (_heights(*rrf_model(nominal, f + step), s) - _heights(*rrf_model(nominal, f - step), s)) / (
            2 * RRF_BUMP)
    return jac


def weakest_direction(jac: np.ndarray):
    """Column-scaled SVD of each printer's (N, k) Jacobian: sigma_min / sigma_max (B,) and the
    weakest direction in factor units, scaled to +1 mm of rod length (B, k)."""
    norms = np.linalg.norm(jac, axis=1, keepdims=True)
    _, sv, vt = np.linalg.svd(jac / norms)
    v = vt[:, -1, :] / norms[:, 0, :]
    return sv[:, -1] / sv[:, 0], v / v[:, 6:7]


def distance_pairs(b: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The commanded end points (B, n, 3) of ``n`` distances measured on a printed object at z = 0:
    1: across the bed along x (span 1.4 b); 2: + along y; 6: Klipper's object, centre to 6 pillars at
    0.65 b at 210, 270, ..., 150 deg."""
    if n <= 2:
        dirs = np.array([[1.0, 0.0], [0.0, 1.0]])[:n]
        a, c = -0.7 * dirs, 0.7 * dirs
    else:
        ang = np.radians([210.0, 270.0, 330.0, 30.0, 90.0, 150.0])
        a = np.zeros((6, 2))
        c = 0.65 * np.stack([np.cos(ang), np.sin(ang)], -1)
    pad = np.zeros((len(a), 1))
    return (b[:, None, None] * np.concatenate([a, pad], 1)[None], b[:, None, None] * np.concatenate([c, pad], 1)[None])


def simulate_distances(pr: Printers, n: int, rng: np.random.Generator):
    """Distance rows: the carriage positions of the two end points (printed with the nominal model)
    and the caliper's reading of the actual distance (0.02 mm gaussian)."""
    a, c = distance_pairs(pr.bed_radius, n)
    sa, sb = inverse(pr.nominal, a), inverse(pr.nominal, c)
    d = np.linalg.norm(forward(pr.true, sa) - forward(pr.true, sb), axis=-1)
    return sa, sb, d + rng.normal(0.0, CALIPER_MM, d.shape)


def ls_with_distances(nominal: Towers, s: np.ndarray, distances, n_factors: int = 7, iterations: int = 6):
    """Weighted Gauss-Newton (own) over RRF's factors from probe heights (sigma 0.01 mm) and
    distances (sigma 0.02 mm)."""
    sa, sb, dist = distances

    def resid(f):
        model, slope = rrf_model(nominal, f)
        rh = _heights(model, slope, s) / NOISE_MM
        rd = (np.linalg.norm(forward(model, sa) - forward(model, sb), axis=-1) - dist) / CALIPER_MM
        return np.concatenate([rh, rd], axis=1)

    f = np.zeros((nominal.n, n_factors))
    for _ in range(iterations):
        r = resid(f)
        jac = np.empty(r.shape + (n_factors,))
        for k in range(n_factors):
            step = np.zeros(n_factors)
            step[k] = RRF_BUMP
            jac[..., k] = (resid(f + step) - resid(f - step)) / (2 * RRF_BUMP)
        f = f + np.linalg.solve(np.einsum("bnk,bnl->bkl", jac, jac), -np.einsum("bnk,bn->bk", jac, r)[..., None])[..., 0]
    return rrf_model(nominal, f)


# ---------------------------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------------------------
def firmware_fits(pr: Printers, s_by_pattern: dict) -> dict:
    """Every firmware fit on every pattern: {(method, pattern): (command, bed slope, seconds)}, and
    {(klipper, pattern, "rounds"): rounds per printer}."""
    out = {}
    for pat, s in s_by_pattern.items():
        for k in (6, 7, 9):
            if k > s.shape[1]:
                continue
            t0 = time.perf_counter()
            model, slope = rrf_calibrate(pr.nominal, s, k)
            out[(f"RRF {k}-factor", pat)] = (towers_command(model), slope, time.perf_counter() - t0)
        t0 = time.perf_counter()
        model, slope, rounds = klipper_calibrate(pr.nominal, s, 6)
        out[("Klipper DELTA_CALIBRATE (6)", pat)] = (towers_command(model), slope, time.perf_counter() - t0)
        out[("Klipper DELTA_CALIBRATE (6)", pat) + ("rounds",)] = rounds
    return out


def summarize(errs: dict[str, np.ndarray]) -> dict[str, float]:
    return {k: float(np.nanmedian(v)) for k, v in errs.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--printers", type=int, default=50)
    ap.add_argument("--quick", action="store_true", help="8 printers (a smoke run)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise-mm", type=float, default=NOISE_MM,
                    help=f"the probe's gaussian trigger-height error, mm (default {NOISE_MM}; 0: the models' own floor)")
    ap.add_argument("--methods", default="rrf,klipper,deltacomp",
                    help="comma-separated subset of rrf, klipper, deltacomp (default all)")
    ap.add_argument("--capped-dof", type=int, default=None,
                    help="deltacomp on rows too few for its automatic choice: the degrees of freedom the "
                    "capped choice leaves (default: deltacomp's own, calibration.fit.CAPPED_DOF)")
    args = ap.parse_args(argv)
    n = 8 if args.quick else args.printers
    methods = {m.strip() for m in args.methods.split(",") if m.strip()}
    bad = methods - {"rrf", "klipper", "deltacomp"}
    if bad:
        ap.error(f"--methods: unknown method(s) {', '.join(sorted(bad))} (expected rrf, klipper, deltacomp)")
    t_start = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    pr = sample_printers(n, rng)
    patterns = {"RRF 13": rrf_points(pr.bed_radius), "Klipper 7": klipper_points(pr.bed_radius)}
    if not (args.noise_mm >= 0 and math.isfinite(args.noise_mm)):
        ap.error(f"--noise-mm: expected a finite number >= 0, got {args.noise_mm}")
    rows = {pat: simulate_probe(pr, xy, args.noise_mm, rng)[0] for pat, xy in patterns.items()}

    results: dict = {}
    zero = np.zeros((n, 2))
    results[("uncalibrated (nominal model)", "-")] = (towers_command(pr.nominal), zero, 0.0)
    fw = firmware_fits(pr, rows)
    for key, val in fw.items():
        if len(key) == 3:
            continue
        if key[0].startswith("RRF") and "rrf" not in methods or key[0].startswith("Klipper") and "klipper" not in methods:
            continue
        results[key] = val
    rounds = {k[1]: v for k, v in fw.items() if len(k) == 3}
    notes = []
    probe_names: dict = {}
    if "deltacomp" in methods:
        try:
            starts = deltacomp_robots(pr)
            for pat, srows in rows.items():
                for level in (False, True):
                    out = deltacomp_fits(starts, srows, level=level, capped_dof=args.capped_dof)
                    name = "deltacomp level bed" if level else "deltacomp"
                    if not level:
                        probe_names[pat] = out["names_all"]
                    results[(name, pat)] = (out["command"], out["slope"], out["seconds"])
                    notes.append(f"{name} on {pat}: printer 0 fitted {out['names']}"
                                 + (f" ({out['capped']})" if out["capped"] else ""))
        except Exception as exc:  # noqa: BLE001 - the firmware half runs regardless; say exactly what failed
            notes.append(f"deltacomp: FAILED: {type(exc).__name__}: {exc}")

    table = []
    for (name, pat), (command, slope, secs) in results.items():
        table.append((name, pat, summarize(errors_left(command, slope, pr.true, pr.bed_radius)), secs))

    # what no probe sees: the weakest direction of the probe heights over RRF's 7 factors
    jac = probe_jacobian(pr.nominal, rows["RRF 13"], 7)
    ratio, direction = weakest_direction(jac)
    med_dir = np.median(direction, axis=0)
    model_plus, _ = rrf_model(pr.nominal, direction)
    grid = bed_grid(pr.bed_radius)
    s_bed = inverse(pr.nominal, np.concatenate([grid, np.zeros(grid.shape[:2] + (1,))], -1))
    dh = forward(model_plus, s_bed)[..., 2] - forward(pr.nominal, s_bed)[..., 2]
    vol = volume_grid(pr.bed_radius)
    s_vol = inverse(pr.nominal, vol)
    dv = forward(model_plus, s_vol) - vol
    scale = xy_scale(dv, vol)

    # the height error the probe noise alone leaves (linearised): sigma * sqrt(mean_grid g' (J'J)^-1 g)
    floors = []
    for pat, srows in rows.items():
        for k in (3, 6, 7, 9):  # 3: the endstops alone, the fewest any fit uses
            if k > srows.shape[1]:
                continue
            jk = probe_jacobian(pr.nominal, srows, k)
            gk = probe_jacobian(pr.nominal, s_bed, k)
            cov = np.linalg.inv(np.einsum("bnk,bnl->bkl", jk, jk))
            var = np.einsum("bmk,bkl,bml->bm", gk, cov, gk)
            floors.append(f"{k} factors on {pat} {np.median(args.noise_mm * np.sqrt(np.mean(var, 1))):.4f} mm")

    # distances fix it: own least squares (RRF's 7 factors + distance rows) and Klipper's extended fit
    dist_rows = []
    for k in (0, 1, 2, 6):
        drng = np.random.default_rng(args.seed + 1000 + k)
        t0 = time.perf_counter()
        if k == 0:
            model, slope = rrf_calibrate(pr.nominal, rows["RRF 13"], 7, iterations=6)
        else:
            dist = simulate_distances(pr, k, drng)
            model, slope = ls_with_distances(pr.nominal, rows["RRF 13"], dist, 7)
        secs = time.perf_counter() - t0
        dist_rows.append((f"own LS, RRF's 7 factors, RRF 13 + {k} distance(s)",
                          summarize(errors_left(towers_command(model), slope, pr.true, pr.bed_radius)), secs))
        if k == 6 and "klipper" in methods:
            t0 = time.perf_counter()
            model, slope, ext_rounds = klipper_calibrate(pr.nominal, rows["Klipper 7"], 9, distances=dist)
            notes.append(f"Klipper extended coordinate descent rounds: median {np.median(ext_rounds):.0f}, "
                         f"max {ext_rounds.max()} (limit 10000)")
            dist_rows.append(("Klipper DELTA_ANALYZE extended (9), Klipper 7 + 6 distances",
                              summarize(errors_left(towers_command(model), slope, pr.true, pr.bed_radius)),
                              time.perf_counter() - t0))
        if k and "deltacomp" in methods:
            try:
                out = deltacomp_fits(deltacomp_robots(pr), rows["RRF 13"], dist, probe_names.get("RRF 13"))
                dist_rows.append((deltacomp_label(f"deltacomp, RRF 13 + {k} distance(s)", out, n),
                                  summarize(errors_left(out["command"], out["slope"], pr.true, pr.bed_radius)),
                                  out["seconds"]))
                notes.append(f"deltacomp with {k} distance(s): printer 0 fitted {out['names']}")
                if out["refusal"]:
                    notes.append(f"deltacomp with {k} distance(s): default refused on {sum(out['fallback'].values())} "
                                 "printer(s), e.g. " + out["refusal"].splitlines()[0])
            except Exception as exc:  # noqa: BLE001
                notes.append(f"deltacomp with {k} distance(s): FAILED: {type(exc).__name__}: {exc}")

    elapsed = time.perf_counter() - t_start
    print(f"{n} printers (seed {args.seed}): delta radius {pr.nominal.radius[:, 0].min():.1f}..{pr.nominal.radius[:, 0].max():.1f} mm, "
          f"rods {pr.nominal.arm[:, 0].min():.1f}..{pr.nominal.arm[:, 0].max():.1f} mm, bed radius "
          f"{pr.bed_radius.min():.1f}..{pr.bed_radius.max():.1f} mm; errors uniform +-{ERRORS}; probe noise {args.noise_mm} mm")
    print(f"machine: {machine()}; total {elapsed:.1f} s")
    print()
    print("| method | pattern | height RMS | height max | 3-D RMS | 3-D max | 3-D* RMS | XY scale error | time (all printers) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, pat, m, secs in table:
        print(f"| {name} | {pat} | {m['h_rms']:.4f} mm | {m['h_max']:.4f} mm | {m['v_rms']:.3f} mm | "
              f"{m['v_max']:.3f} mm | {m['v_star']:.3f} mm | {m['scale_pct']:.3f} % | {secs:.2f} s |")
    print("\nmedians over the printers; height over the bed disc (commanded z = 0), 3-D over the "
          f"{HEIGHT_MM:.0f} mm tall cylinder; 3-D*: without the best XY translation and turn about z")
    for name, pat, m, _ in table:
        if name.startswith(("RRF 6", "deltacomp")):
            print(f"{name} on {pat}: 3-D* RMS in the z = 0 layer {m['v_star_bed']:.3f} mm, in the z = {HEIGHT_MM:.0f} mm "
                  f"layer {m['v_star_top']:.3f} mm (each layer's own best XY translation and turn removed)")
    for pat, r in rounds.items():
        print(f"Klipper coordinate descent rounds on {pat}: median {np.median(r):.0f}, max {r.max()} (limit 10000)")
    print(f"height RMS the probe noise alone leaves in a least-squares fit of RRF's factors (linearised, "
          f"median): {'; '.join(floors)}")
    print("\nWhat no probe sees (RRF 13 rows, RRF's 7 factors, column-scaled SVD of d height / d factor):")
    print(f"  sigma_min / sigma_max: median {np.median(ratio):.2e} (range {ratio.min():.2e}..{ratio.max():.2e})")
    print("  weakest direction (median over printers, per +1 mm rod): "
          + ", ".join(f"{nm} {v:+.3f}" for nm, v in zip(RRF_FACTORS[:7], med_dir)))
    print(f"  moving 1 mm of rod along it changes the probed bed height by {np.median(np.sqrt(np.mean(dh**2, 1))):.4f} mm RMS "
          f"(median) but the XY scale by {np.median(scale) * 100:+.3f} % ({np.median(np.sqrt(np.mean(np.sum(dv**2, -1), 1))):.3f} mm 3-D RMS)")
    print("\n| fit | height RMS | height max | 3-D RMS | 3-D max | 3-D* RMS | XY scale error | time |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, m, secs in dist_rows:
        print(f"| {name} | {m['h_rms']:.4f} mm | {m['h_max']:.4f} mm | {m['v_rms']:.3f} mm | {m['v_max']:.3f} mm | "
              f"{m['v_star']:.3f} mm | {m['scale_pct']:.3f} % | {secs:.2f} s |")
    print(f"distances: caliper noise {CALIPER_MM} mm; 1: across the bed along x (1.4 b), 2: + along y, "
          "6: Klipper's object (centre to 6 pillars at 0.65 b)")
    for note in notes:
        print(note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
