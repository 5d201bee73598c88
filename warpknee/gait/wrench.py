"""The distal wrench on the knee (METHOD section 3), in the knee (femur) frame.

The shank and foot are one body for the knee: the net force is F = GRF + shank weight + foot
weight, and the moment about the knee centre is the reported external knee moment M. F is
applied along a line whose moment about the knee centre is the part of M perpendicular to F,
plus a free couple equal to the part of M along F; together they reproduce F and M exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpknee.gait.cohort import Instant
from warpknee.model.jcs import KNEE_RIGHT
from warpknee.msk.skeleton import FOOT_WEIGHT_N, SHANK_WEIGHT_N


@dataclass(frozen=True)
class DistalWrench:
    force_N: np.ndarray  # (3,) knee frame
    moment_Nm: np.ndarray  # (3,) external knee moment vector, knee frame
    line_point_mm: np.ndarray  # point of the force's line closest to the knee centre
    free_couple_Nm: np.ndarray  # (3,)
    residual_Nm: float  # |p x F + C - M|: round-off only

    @property
    def line_offset_mm(self) -> float:
        return float(np.linalg.norm(self.line_point_mm))

    def mirrored(self) -> DistalWrench:
        """The wrench on the mirror-image knee (reflected through z -> -z): forces and points
        reflect, moments (axial vectors) reflect and change sign."""
        s = np.array([1.0, 1.0, -1.0])
        return DistalWrench(
            self.force_N * s, -self.moment_Nm * s, self.line_point_mm * s, -self.free_couple_Nm * s, self.residual_Nm
        )


def distal_wrench(
    instant: Instant,
    body_weight_N: float,
    shank_weight_N: float = SHANK_WEIGHT_N,
    foot_weight_N: float = FOOT_WEIGHT_N,
) -> DistalWrench:
    pose = instant.pose
    f_lab = np.array(instant.grf_BW) * body_weight_N + np.array([0.0, -(shank_weight_N + foot_weight_N), 0.0])
    force = pose.r_hip.T @ f_lab  # pelvis (lab) -> femur frame
    moment = KNEE_RIGHT.vector_from_moments(instant.knee_moment, pose.r_knee)
    f2 = float(force @ force)
    if f2 == 0.0:
        return DistalWrench(force, moment, np.zeros(3), moment.copy(), 0.0)
    along = (moment @ force) / f2 * force
    perp = moment - along
    point_m = np.cross(force, perp) / f2
    residual = float(np.linalg.norm(np.cross(point_m, force) + along - moment))
    return DistalWrench(force, moment, 1e3 * point_m, along, residual)
