"""Rigid stops between bones: a sphere on one body against a plane of the fixed femur.

The knee's tibial spines (the intercondylar eminence) are two such stops: each tubercle is a
sphere on the tibia that the intercondylar notch's wall on its side (a plane of the femur
frame) keeps from sliding under the condyle. Forces in N, lengths in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpknee.model.ligaments import BodyPoint


@dataclass(frozen=True)
class PlaneStop:
    """A sphere of ``radius_mm`` about ``centre`` (a body point) kept on the side of the plane
    n . x = ``offset_mm`` that the unit ``normal`` n points to. Past first touch the plane
    pushes it back with the force k d^2 / (2 d_t) for a penetration d <= d_t, k (d - d_t / 2)
    beyond (k ``stiffness_N_per_mm``, d_t ``transition_mm``); clear of the plane, nothing."""

    name: str
    centre: BodyPoint
    radius_mm: float
    normal: tuple[float, float, float]
    offset_mm: float
    stiffness_N_per_mm: float
    transition_mm: float

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=float)
        if n.shape != (3,) or not np.isclose(np.linalg.norm(n), 1.0, atol=1e-9):
            raise ValueError(f"stop {self.name}: normal must be a unit 3-vector, got {self.normal!r}")
        for field_name in ("radius_mm", "transition_mm"):
            v = getattr(self, field_name)
            if not (np.isfinite(v) and v >= 0.0) or (field_name == "transition_mm" and v == 0.0):
                raise ValueError(f"stop {self.name}: {field_name} must be positive, got {v!r}")
        if not (np.isfinite(self.stiffness_N_per_mm) and self.stiffness_N_per_mm > 0.0):
            raise ValueError(f"stop {self.name}: stiffness_N_per_mm must be positive, got {self.stiffness_N_per_mm!r}")

    def gap_mm(self, centre: np.ndarray) -> float:
        """The sphere's clearance to the plane (mm) with its centre at ``centre``."""
        return float(np.dot(self.normal, centre) - self.offset_mm - self.radius_mm)
