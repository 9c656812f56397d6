"""The instrument frame: the rigid transform from the robot frame to a measuring instrument's,
its derivative by its six parameters, and its first estimate from point pairs (Kabsch)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..kinematics import rot

__all__ = ["InstrumentFrame"]


def _rot3(axis: int, angle: float) -> NDArray[np.float64]:
    """3x3 rotation about axis 0/1/2 (x/y/z), the upper block of :func:`kinematics.rot`."""
    return rot("xyz"[axis], angle)[:3, :3]


def _drot3(axis: int, angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    i, j = {0: (1, 2), 1: (2, 0), 2: (0, 1)}[axis]
    D = np.zeros((3, 3))
    D[i, i] = D[j, j] = -s
    D[i, j], D[j, i] = -c, c
    return D


@dataclass(frozen=True)
class InstrumentFrame:
    """Rigid transform from the robot frame to the instrument frame: ``m = rotation @ p +
    translation_mm``.

    Internally ``rotation = R0 Rx(rx) Rz(rz) Ry(ry)`` and ``translation = R0 Rx Rz t`` with
    ``params = (t_x, t_y, t_z, rx, ry, rz)`` (mm, rad) and a fixed ``R0``.
    """

    params: NDArray[np.float64]
    R0: NDArray[np.float64]

    @classmethod
    def identity(cls) -> "InstrumentFrame":
        return cls(np.zeros(6), np.eye(3))

    @classmethod
    def from_transform(cls, rotation: NDArray[np.float64], translation_mm: NDArray[np.float64]
                       ) -> "InstrumentFrame":
        """The frame ``m = rotation @ p + translation_mm``: ``rotation`` (3, 3) robot to
        instrument, ``translation_mm`` (3,) where the robot's origin is in the instrument frame.
        ``rotation`` becomes ``R0`` and the parameters ``(rotation.T @ translation_mm, 0, 0, 0)``."""
        R = np.asarray(rotation, dtype=float)
        return cls(np.concatenate([R.T @ np.asarray(translation_mm, dtype=float), np.zeros(3)]), R)

    @classmethod
    def from_euler_deg(cls, translation_mm: NDArray[np.float64] = (0.0, 0.0, 0.0),
                       angles_deg: NDArray[np.float64] = (0.0, 0.0, 0.0)) -> "InstrumentFrame":
        """:meth:`from_transform` with the rotation given as x-y-z Euler angles (extrinsic), deg."""
        from scipy.spatial.transform import Rotation

        return cls.from_transform(Rotation.from_euler("xyz", angles_deg, degrees=True).as_matrix(),
                                  translation_mm)

    @property
    def _parts(self):
        t = self.params[:3]
        rx, ry, rz = self.params[3:]
        Rx, Ry, Rz = _rot3(0, rx), _rot3(1, ry), _rot3(2, rz)
        return t, Rx, Ry, Rz

    @property
    def rotation(self) -> NDArray[np.float64]:
        """(3, 3) rotation, robot frame to instrument frame."""
        _, Rx, Ry, Rz = self._parts
        return self.R0 @ Rx @ Rz @ Ry

    @property
    def translation_mm(self) -> NDArray[np.float64]:
        """(3,) mm: where the robot's origin is in the instrument frame."""
        t, Rx, _, Rz = self._parts
        return self.R0 @ Rx @ Rz @ t

    def apply(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Robot-frame points ``(..., 3)`` mm to the instrument frame."""
        return p @ self.rotation.T + self.translation_mm

    def inverse_apply(self, m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Instrument-frame points ``(..., 3)`` mm to the robot frame."""
        return (m - self.translation_mm) @ self.rotation

    def jacobian(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """``d apply(p) / d params``, shape ``(..., 3, 6)``."""
        t, Rx, Ry, Rz = self._parts
        rx, ry, rz = self.params[3:]
        A = self.R0 @ Rx @ Rz
        q = p @ Ry.T + t
        w = q @ Rz.T
        dT = np.broadcast_to(A, p.shape[:-1] + (3, 3))
        d_ry = (p @ _drot3(1, ry).T) @ A.T
        d_rz = (q @ _drot3(2, rz).T) @ (self.R0 @ Rx).T
        d_rx = (w @ _drot3(0, rx).T) @ self.R0.T
        return np.concatenate([dT, d_rx[..., None], d_ry[..., None], d_rz[..., None]], axis=-1)

    def to_dict(self) -> dict[str, Any]:
        from scipy.spatial.transform import Rotation

        R = self.rotation
        return {
            "rotation_matrix": R.tolist(),
            "rotation_vector_deg": np.degrees(Rotation.from_matrix(R).as_rotvec()).tolist(),
            "translation_mm": self.translation_mm.tolist(),
            "convention": "instrument = rotation @ robot + translation_mm",
        }


def _kabsch(p: NDArray[np.float64], m: NDArray[np.float64]) -> InstrumentFrame:
    """The rigid transform that best maps robot points ``p`` onto measured ``m`` (least squares)."""
    pc, mc = p.mean(0), m.mean(0)
    H = (p - pc).T @ (m - mc)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    c = mc - R @ pc
    return InstrumentFrame(np.concatenate([R.T @ c, np.zeros(3)]), R)
