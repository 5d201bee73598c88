"""Rigid bodies (bones) and the parametrisation of their orientation. Lengths in mm."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from warpknee.model.jcs import JointCoordinateSystem

CARDAN = JointCoordinateSystem("cardan Z-X-Y", (1.0, 1.0, 1.0), ("rz", "rx", "ry"))


@dataclass
class RigidBody:
    """A rigid body with a reference point and the mesh nodes tied to it.

    Its orientation is described by three angles of ``rotation_axes`` (a Grood-Suntay JCS
    relative to the global frame, e.g. the knee JCS for the tibia when the femur is the fixed
    global frame), so prescribed JCS rotations are plain prescribed degrees of freedom and the
    reaction at a prescribed angle is its conjugate JCS moment.
    """

    name: str
    reference_point: tuple[float, float, float]
    nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))
    rotation_axes: JointCoordinateSystem = CARDAN

    def __post_init__(self) -> None:
        self.nodes = np.asarray(self.nodes, dtype=np.int32)
        if np.asarray(self.reference_point).shape != (3,):
            raise ValueError(f"body {self.name}: reference_point must have 3 coordinates")
