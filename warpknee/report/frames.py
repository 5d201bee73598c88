"""The knee's state in a bone's frame, for pictures drawn as the bone is seen."""

from __future__ import annotations

import numpy as np


def in_tibia_frame(run, nodes: np.ndarray) -> np.ndarray:
    """The deformed positions (mm) of mesh ``nodes`` with the tibia's rigid motion taken back:
    R^T (x - c - t) + c for the tibia's rotation R, translation t and reference point c, so
    that nodes moving with the tibia come back to where they were."""
    rigid, u = run.layout.rigid, run.solver.u
    b = [body.name for body in rigid.bodies].index("tibia")
    rot = rigid.bodies[b].rotation_axes.rotation(u[rigid.r_node(b)], degrees=False)
    move, centre = u[rigid.t_node(b)], rigid.centres[b]
    return centre + (run.knee.mesh.points[nodes] + u[nodes] - centre - move) @ rot  # row-wise R^T
