"""Segment geometry of the lower limb (gait2392 scaled by 0.9, METHOD section 2), in metres.

Frames (X anterior, Y superior, Z lateral): the pelvis (lab) frame; the femur frame with its
origin at the hip centre; the knee frame (the knee FE model's global frame) with femur axes and
its origin at the knee centre; the tibia frame at the knee centre; the foot (calcaneus) frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpknee.model.jcs import HIP_RIGHT, KNEE_RIGHT
from warpknee.msk.muscles import PathPoint

SCALE = 0.9
HIP_IN_PELVIS = np.array([-0.0707, -0.0661, 0.0835])
# knee centre 356 mm (scaled) distal to the hip centre (METHOD section 2), on the femur's Y axis
KNEE_IN_FEMUR = np.array([0.0, -0.3956, 0.0])
ANKLE_IN_TIBIA = np.array([0.0, -0.43, 0.0])
CALCN_IN_ANKLE = np.array([-0.04877, -0.04195, 0.00792])  # gait2392 subtalar joint in the talus
SHANK_WEIGHT_N = 29.78
FOOT_WEIGHT_N = 7.98


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Pose:
    """Joint angles of one instant, degrees (hip and knee JCS; ankle dorsiflexion)."""

    hip: tuple[float, float, float]
    knee: tuple[float, float, float]
    ankle: float

    @property
    def r_hip(self) -> np.ndarray:
        """Femur orientation in the pelvis frame."""
        return HIP_RIGHT.rotation(self.hip)

    @property
    def r_knee(self) -> np.ndarray:
        """Tibia orientation in the femur (knee) frame."""
        return KNEE_RIGHT.rotation(self.knee)

    @property
    def r_ankle(self) -> np.ndarray:
        """Foot orientation in the tibia frame (dorsiflexion about +Z)."""
        return rot_z(np.radians(self.ankle))


class Skeleton:
    """Positions of body-fixed points at a pose; the scale applies to all gait2392 lengths."""

    def __init__(self, scale: float = SCALE) -> None:
        self.scale = scale
        self.hip = scale * HIP_IN_PELVIS
        self.knee_in_femur = scale * KNEE_IN_FEMUR
        self.ankle_in_tibia = scale * ANKLE_IN_TIBIA
        self.calcn_in_ankle = scale * CALCN_IN_ANKLE

    def in_pelvis(self, body: str, local: np.ndarray, pose: Pose) -> np.ndarray:
        """A point given in gait2392 body coordinates (unscaled), in the pelvis frame."""
        p = self.scale * np.asarray(local, dtype=float)
        if body == "pelvis":
            return p
        rh = pose.r_hip
        if body == "femur_r":
            return self.hip + rh @ p
        rk = pose.r_knee
        if body == "tibia_r":
            return self.hip + rh @ (self.knee_in_femur + rk @ p)
        if body == "calcn_r":
            foot = self.ankle_in_tibia + pose.r_ankle @ (self.calcn_in_ankle + p)
            return self.hip + rh @ (self.knee_in_femur + rk @ foot)
        raise ValueError(f"unknown body {body!r}")

    def knee_centre(self, pose: Pose) -> np.ndarray:
        return self.hip + pose.r_hip @ self.knee_in_femur

    def ankle_centre(self, pose: Pose) -> np.ndarray:
        return self.hip + pose.r_hip @ (self.knee_in_femur + pose.r_knee @ self.ankle_in_tibia)

    def tibia_to_pelvis(self, pose: Pose) -> np.ndarray:
        return pose.r_hip @ pose.r_knee


def active_points(path: tuple[PathPoint, ...], pose: Pose) -> list[PathPoint]:
    hf, kf = np.radians(pose.hip[0]), np.radians(pose.knee[0])
    return [p for p in path if p.active(hf, kf)]
