"""Moment arms of the muscles at the hip, knee and ankle, as JCS components (m = N m per N).

Hip and ankle: straight lines between the gait2392 path points on either side of the joint
(METHOD section 5, no wrapping). Knee: the lines of action of METHOD section 4.6 in a rigid
knee (the FE knee replaces this once the driver supplies its lever arms).

A muscle pulls the distal body's attachment towards the proximal one; its moment on the distal
body about the joint centre is projected on the joint's signed JCS axes, so a component is
positive when the muscle tends to flex, adduct or internally rotate (dorsiflex at the ankle).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from warpknee.model.jcs import HIP_RIGHT, KNEE_RIGHT
from warpknee.msk.muscles import PathPoint, muscle_paths
from warpknee.msk.skeleton import KNEE_IN_FEMUR, Pose, Skeleton, active_points

BODY_ORDER = {"pelvis": 0, "femur_r": 1, "tibia_r": 2, "calcn_r": 3}
JOINT_SPLIT = {"hip": 1, "knee": 2, "ankle": 3}  # the joint between body orders k - 1 and k


def crossing_segment(points: list[PathPoint], joint: str) -> tuple[PathPoint, PathPoint] | None:
    """The path segment that spans ``joint`` (proximal point, distal point), if any."""
    k = JOINT_SPLIT[joint]
    for a, b in zip(points[:-1], points[1:], strict=True):
        if BODY_ORDER[a.body] < k <= BODY_ORDER[b.body]:
            return a, b
    return None


def _segment(name: str, joint: str, pose: Pose) -> tuple[PathPoint, PathPoint]:
    path = muscle_paths()[name]
    seg = crossing_segment(active_points(path, pose), joint)
    if seg is None:
        # e.g. rectus femoris: its active gait path ends on the patella (not a gait2392 point);
        # its line at the hip is taken to gait2392's distal femoral via point
        seg = crossing_segment(list(path), joint)
    if seg is None:
        raise ValueError(f"muscle {name} does not cross the {joint}")
    return seg


def hip_lever_arms(names: list[str], pose: Pose, skeleton: Skeleton) -> np.ndarray:
    """(n, 3): hip flexion, adduction, internal-rotation moment arms (m)."""
    axes = HIP_RIGHT.axes(pose.r_hip)
    out = np.zeros((len(names), 3))
    for i, name in enumerate(names):
        a, b = _segment(name, "hip", pose)
        pa, pb = skeleton.in_pelvis(a.body, a.position, pose), skeleton.in_pelvis(b.body, b.position, pose)
        u = (pa - pb) / np.linalg.norm(pa - pb)
        out[i] = axes.T @ np.cross(pb - skeleton.hip, u)
    return out


def ankle_lever_arms(names: list[str], pose: Pose, skeleton: Skeleton) -> np.ndarray:
    """(n,): ankle dorsiflexion moment arms (m) about the tibia's Z axis through the ankle."""
    rt = skeleton.tibia_to_pelvis(pose)
    knee = skeleton.knee_centre(pose)
    out = np.zeros(len(names))
    for i, name in enumerate(names):
        a, b = _segment(name, "ankle", pose)
        pa = rt.T @ (skeleton.in_pelvis(a.body, a.position, pose) - knee)
        pb = rt.T @ (skeleton.in_pelvis(b.body, b.position, pose) - knee)
        u = (pa - pb) / np.linalg.norm(pa - pb)
        out[i] = np.cross(pb - skeleton.ankle_in_tibia, u)[2]
    return out


def path_length(name: str, pose: Pose, skeleton: Skeleton, joint: str | None = None) -> float:
    """Length (m) of the active straight-line path, or of its segment spanning ``joint``."""
    if joint is not None:
        pts = list(_segment(name, joint, pose))
    else:
        pts = active_points(muscle_paths()[name], pose)
    xs = [skeleton.in_pelvis(p.body, p.position, pose) for p in pts]
    return float(sum(np.linalg.norm(b - a) for a, b in zip(xs[:-1], xs[1:], strict=True)))


class KneeLeverArms(Protocol):
    """What the static optimisation needs from a knee model."""

    equations: tuple[str, ...]  # which JCS components ("flexion", "adduction", "internal")

    def lever_arms(self, names: list[str], pose: Pose) -> np.ndarray:
        """(n, 3) knee JCS moment arms (m) of the named muscles (zero if not crossing)."""
        ...


@dataclass(frozen=True)
class KneeLine:
    """A knee muscle's line of action (METHOD 4.6): angles in degrees, positive lateral/anterior."""

    axis: str  # "femur" (quadriceps) or "tibia"
    frontal_deg: float  # + lateral, - medial
    sagittal_deg: float  # + anterior, - posterior
    point: str  # "tuberosity", "tibia-distal" or "femur-origin"


KNEE_LINES = {
    "RF": KneeLine("femur", 0.0, 4.0, "tuberosity"),
    "VIM": KneeLine("femur", 0.0, 4.0, "tuberosity"),
    "VL": KneeLine("femur", 22.0, 0.0, "tuberosity"),
    "VMO": KneeLine("femur", -41.0, 0.0, "tuberosity"),
    "BFLH": KneeLine("tibia", -11.8, 0.0, "tibia-distal"),
    "BFSH": KneeLine("tibia", -11.8, 0.0, "tibia-distal"),
    "SM": KneeLine("tibia", 7.0, -16.1, "tibia-distal"),
    "ST": KneeLine("tibia", -7.1, -18.7, "tibia-distal"),
    "SR": KneeLine("tibia", -7.1, -18.7, "tibia-distal"),
    "GA": KneeLine("tibia", -7.1, -18.7, "tibia-distal"),
    "GM": KneeLine("tibia", -5.3, 0.0, "femur-origin"),
    "GL": KneeLine("tibia", 4.8, 0.0, "femur-origin"),
}
# patellar tendon insertion on the tibia (METHOD 4.2), m, knee frame at the reference pose
TUBEROSITY = np.array([34.9, -48.2, 13.4]) * 1e-3


def line_direction(line: KneeLine) -> np.ndarray:
    """The unit direction of a muscle's line of action at full extension (knee frame), from its
    sagittal and frontal angles to the bone's long axis (METHOD 4.6)."""
    d = np.array([np.tan(np.radians(line.sagittal_deg)), 1.0, np.tan(np.radians(line.frontal_deg))])
    return d / np.linalg.norm(d)


class RigidKnee:
    """Rigid-knee estimate of the knee moment arms from METHOD 4.6.

    Hamstrings pull their distal gait2392 tibial point along their line; the gastrocnemius acts
    on the shank-foot along its line through its femoral origin; the quadriceps act through a
    patellar tendon at the tuberosity parallel to the tibial shaft, each head with the efficiency
    cos(angle to the femoral axis) (patellar tendon / quadriceps force ratio 1). By default the
    rigid knee is a hinge: only the flexion equation is given to the muscles and its joint carries
    ab/adduction and axial moments passively.
    """

    def __init__(self, equations: tuple[str, ...] = ("flexion",), skeleton: Skeleton | None = None) -> None:
        bad = set(equations) - {"flexion", "adduction", "internal"}
        if bad or not equations:
            raise ValueError(f"knee equations must be among flexion, adduction, internal, got {equations!r}")
        self.equations = tuple(equations)
        self.skeleton = skeleton or Skeleton()

    def _point(self, name: str, line: KneeLine) -> np.ndarray:
        s = self.skeleton.scale
        if line.point == "tuberosity":
            return TUBEROSITY
        path = muscle_paths()[name]
        if line.point == "tibia-distal":
            return s * np.array([p.position for p in path if p.body == "tibia_r"][-1])
        femur = [p for p in path if p.body == "femur_r"][0]
        return s * (np.array(femur.position) - KNEE_IN_FEMUR)

    def lever_arms(self, names: list[str], pose: Pose) -> np.ndarray:
        rk = pose.r_knee
        axes = KNEE_RIGHT.axes(rk)
        out = np.zeros((len(names), 3))
        for i, name in enumerate(names):
            line = KNEE_LINES.get(name)
            if line is None:
                continue
            d = line_direction(line)
            p = self._point(name, line)
            if line.axis == "femur":  # quadriceps through the patellar tendon
                m = d[1] * np.cross(rk @ p, rk @ np.array([0.0, 1.0, 0.0]))
            elif line.point == "femur-origin":
                m = np.cross(p, rk @ d)
            else:
                m = np.cross(rk @ p, rk @ d)
            out[i] = axes.T @ m
        return out
