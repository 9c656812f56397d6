"""Distances between the tool positions of two poses (a ball bar, a measured artefact):
``thetaA1_deg..thetaA3_deg,thetaB1_deg..thetaB3_deg,distance_mm[,sigma_mm]``, 1 equation per
row; no rigid transform changes a distance, so the rows do not see the instrument frame."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .base import MeasurementKind, MeasurementRows

__all__ = ["DistanceKind", "DISTANCE"]


class DistanceKind(MeasurementKind):
    """A row measures ``|T(theta_A) - T(theta_B)|``."""

    name = "distance"
    plural = "distances"
    pose_columns = (("thetaA1_deg", "thetaA2_deg", "thetaA3_deg"), ("thetaB1_deg", "thetaB2_deg", "thetaB3_deg"))
    value_columns = ("distance_mm",)
    pose_names = ("A", "B")
    theta_arrays = ("theta_a", "theta_b")
    value_array = "distance"
    sigma_array = "distance_sigma"
    value_shape = ()
    sees_frame = False
    frame_pose = None
    plan_unit = "pairs"

    def predict(self, tool: NDArray[np.float64], frame) -> NDArray[np.float64]:
        return np.linalg.norm(tool[0] - tool[1], axis=-1)[:, None]

    def jacobian(self, tool: NDArray[np.float64], dtool: NDArray[np.float64], frame):
        diff = tool[0] - tool[1]
        dist = np.linalg.norm(diff, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = diff / dist[:, None]
        return np.einsum("nk,nkp->np", u, dtool[0] - dtool[1])[:, None, :], None

    def value_checks(self, rows: MeasurementRows):
        return [("distance row(s) with distance_mm <= 0", ~(rows.values[:, 0] > 0))]


DISTANCE = DistanceKind()
