"""Musculoskeletal pieces: joint coordinate systems, joints, lever arms, static optimisation."""

from warpknee.model.jcs import HIP_RIGHT, KNEE_RIGHT, JointCoordinateSystem

__all__ = ["HIP_RIGHT", "KNEE_RIGHT", "JointCoordinateSystem"]
