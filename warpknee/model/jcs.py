"""Grood & Suntay (1983) joint coordinate systems (METHOD section 1).

Frames: X anterior, Y superior, Z lateral (right side). The proximal body's Z axis is the first
JCS axis e1, the distal body's Y axis is the third axis e3, and the floating axis is
e2 = (e3 x e1) / |e3 x e1|. The three angles are rotations about these axes, which makes the
distal body's orientation

    R = Rz(s1 * theta1) Rx(s2 * theta2) Ry(s3 * theta3)

(columns of R: the distal body's axes in the proximal frame), with signs s chosen so that the
clinical positive senses hold: for a right knee flexion is a rotation about -Z (s1 = -1),
adduction (varus) about +e2 and internal rotation of the tibia about +e3.

Moments. The angular velocity of this parametrisation is exactly
omega = sum_i s_i * dtheta_i * e_i, so the JCS moment components conjugate to the angles (virtual
work M . dtheta = m . omega) are the projections M_i = s_i e_i . m of the moment vector m; the
moment vector follows back from them with the dual basis of the (non-orthogonal) signed axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class JointCoordinateSystem:
    """A Grood-Suntay JCS with per-axis signs; angles in degrees unless ``degrees=False``."""

    name: str
    signs: tuple[float, float, float]
    angle_names: tuple[str, str, str] = ("flexion", "adduction", "internal")

    def rotation(self, angles, degrees: bool = True) -> np.ndarray:
        """Orientation of the distal body in the proximal frame from the three JCS angles."""
        t = np.radians(angles) if degrees else np.asarray(angles, dtype=float)
        s1, s2, s3 = self.signs
        return _rz(s1 * t[0]) @ _rx(s2 * t[1]) @ _ry(s3 * t[2])

    def angles(self, rotation: np.ndarray, degrees: bool = True) -> np.ndarray:
        """JCS angles of an orientation (valid while the floating-axis angle stays within +-90 deg)."""
        r = np.asarray(rotation, dtype=float)
        s1, s2, s3 = self.signs
        a = np.arcsin(np.clip(r[2, 1], -1.0, 1.0))
        phi = np.arctan2(-r[0, 1], r[1, 1])
        psi = np.arctan2(-r[2, 0], r[2, 2])
        out = np.array([s1 * phi, s2 * a, s3 * psi])
        return np.degrees(out) if degrees else out

    def axes(self, rotation: np.ndarray) -> np.ndarray:
        """Signed JCS axes (s1 e1, s2 e2, s3 e3) as the columns of a 3x3 matrix (proximal frame)."""
        r = np.asarray(rotation, dtype=float)
        e1 = np.array([0.0, 0.0, 1.0])
        e3 = r[:, 1]
        e2 = np.cross(e3, e1)
        norm = np.linalg.norm(e2)
        if norm < 1e-12:
            raise ValueError(f"{self.name}: JCS is singular (distal Y axis parallel to proximal Z)")
        return np.stack([self.signs[0] * e1, self.signs[1] * e2 / norm, self.signs[2] * e3], axis=1)

    def moments_from_vector(self, moment: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """JCS components (conjugate to the angles) of a moment vector given in the proximal frame."""
        return self.axes(rotation).T @ np.asarray(moment, dtype=float)

    def vector_from_moments(self, components, rotation: np.ndarray) -> np.ndarray:
        """Moment vector (proximal frame) from JCS components: the dual basis of the signed axes."""
        return np.linalg.solve(self.axes(rotation).T, np.asarray(components, dtype=float))

    def dual_basis(self, rotation: np.ndarray) -> np.ndarray:
        """Columns d_i with d_i . (s_j e_j) = delta_ij."""
        return np.linalg.inv(self.axes(rotation)).T

    def mirrored(self, name: str | None = None) -> JointCoordinateSystem:
        """The JCS of the mirror-image joint (reflected through z -> -z): the reflection keeps a
        rotation about Z and reverses those about X and Y (S Rz(a) S = Rz(a), S Rx(b) S = Rx(-b),
        S Ry(c) S = Ry(-c)), so the same clinical angles give the reflected orientation."""
        s1, s2, s3 = self.signs
        return JointCoordinateSystem(name or f"{self.name}, mirrored", (s1, -s2, -s3), self.angle_names)


KNEE_RIGHT = JointCoordinateSystem("right knee", (-1.0, 1.0, 1.0))
KNEE_LEFT = KNEE_RIGHT.mirrored("left knee")
HIP_RIGHT = JointCoordinateSystem("right hip", (1.0, 1.0, 1.0))
