"""Where the knee's muscles act on the FE knee (METHOD 4.6) and their moment arms in its state.

Each knee muscle is a force of unknown magnitude along a fixed line through a body point:

- quadriceps (RF, VIM, VL, VMO) on the patella's base (superior pole), along directions fixed
  in the femur;
- hamstrings (BFLH, BFSH, SM, ST, SR, GA) at their distal gait2392 tibial points, along
  directions fixed in the tibia;
- gastrocnemius (GM, GL) on the shank-foot along a line through its femoral origin, parallel to
  the tibia in the sagittal plane. The FE knee carries it as a tibia point that sits on the
  femoral origin at the instant's pose (the shank and foot are one rigid body with the tibia).

Moment arms are JCS components (m = N m per N) of the moment about the tibia's reference point,
the convention of ``warpknee.msk`` (positive when the muscle tends to flex, adduct or internally
rotate the tibia).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpknee.geometry.knee.parts import patella_frame
from warpknee.model.ligaments import BodyPoint
from warpknee.msk.lever_arms import KNEE_LINES, RigidKnee, line_direction
from warpknee.msk.skeleton import Pose, Skeleton

QUADRICEPS = tuple(n for n, line in KNEE_LINES.items() if line.axis == "femur")


@dataclass(frozen=True)
class KneeMuscle:
    """One muscle's load on the FE knee at an instant's pose (knee frame, mm)."""

    name: str
    point: BodyPoint  # its body point, reference position
    direction: np.ndarray  # unit vector of the force on that body, global, at the instant's pose

    def mirrored(self) -> KneeMuscle:
        """The same muscle on the mirror-image knee (reflected through z -> -z)."""
        s = np.array([1.0, 1.0, -1.0])
        p = BodyPoint(self.point.body, tuple(float(v) for v in np.asarray(self.point.position) * s))
        return KneeMuscle(self.name, p, self.direction * s)


def knee_muscles(
    knee, pose: Pose, skeleton: Skeleton | None = None, origin_shift_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> list[KneeMuscle]:
    """The twelve knee muscles of METHOD 4.6 placed on ``knee`` at ``pose`` (clinical angles);
    on a left knee (``knee.side``) the gait2392 right leg's lines, reflected. ``origin_shift_mm``:
    the femoral origins (the gastrocnemius's) moved by this much in the femur frame (X anterior,
    Y superior, Z lateral of a right knee), the muscle study's variants."""
    skeleton = skeleton or Skeleton()
    rigid = RigidKnee(skeleton=skeleton)
    rot = pose.r_knee
    d = knee.spec.dimensions
    centre, _, e_t = patella_frame(d)
    base = centre + 0.5 * d.patella_height * e_t  # superior pole, in the patella's own SI axis
    out = []
    for name, line in KNEE_LINES.items():
        direction = line_direction(line)
        if line.axis == "femur":
            out.append(KneeMuscle(name, BodyPoint("patella", tuple(base.tolist())), direction))
            continue
        p = 1e3 * rigid._point(name, line)
        if line.point == "femur-origin":
            # a tibia point that lies on the femoral origin once the tibia is rotated to the pose
            p = rot.T @ (p + np.asarray(origin_shift_mm, dtype=float))
        out.append(KneeMuscle(name, BodyPoint("tibia", tuple(p.tolist())), rot @ direction))
    return [m.mirrored() for m in out] if knee.side == "left" else out


class FEKneeLeverArms:
    """Knee moment arms from the FE state (``KneeLeverArms`` protocol of ``warpknee.msk``) for
    the JCS equations ``equations`` (all three by default; a rotation the knee is left free in
    balances its own moment, so its equation is left out); muscles that do not load the knee
    have zero arms."""

    def __init__(
        self, arms_m: dict[str, np.ndarray], equations: tuple[str, ...] = ("flexion", "adduction", "internal")
    ) -> None:
        bad = set(equations) - {"flexion", "adduction", "internal"}
        if bad or not equations:
            raise ValueError(f"knee equations must be among flexion, adduction, internal, got {equations!r}")
        self.arms_m = {k: np.asarray(v, dtype=float) for k, v in arms_m.items()}
        self.equations = tuple(equations)

    def lever_arms(self, names: list[str], pose: Pose) -> np.ndarray:
        out = np.zeros((len(names), 3))
        for i, n in enumerate(names):
            if n in self.arms_m:
                out[i] = self.arms_m[n]
        return out
