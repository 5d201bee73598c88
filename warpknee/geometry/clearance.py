"""Clearance between parts that no contact pair keeps apart (mm)."""

from __future__ import annotations

import numpy as np

from warpknee.geometry.mesh import HexMesh
from warpknee.geometry.raycast import signed_distances


def unpaired_clearance(mesh: HexMesh, x: np.ndarray, unpaired: dict[str, tuple[str, ...]], device: str = "cpu") -> dict:
    """For every part and surface of ``unpaired`` (part -> surfaces that must stay out of it),
    the smallest signed distance (mm) of the surface's nodes to the part's closed boundary in
    the configuration ``x`` (node positions), negative inside it; and the smallest of all."""
    faces, owner = mesh.boundary_faces()
    out = {}
    for part, surfaces in unpaired.items():
        quads = faces[np.isin(owner, mesh.element_sets[part])]
        for name in surfaces:
            nodes = np.unique(mesh.surfaces[name])
            d = signed_distances(x, quads, x[nodes], max_distance=100.0, device=device)
            out[f"{name} / {part}"] = float(d.min())
    return {"surfaces_mm": out, "smallest_mm": min(out.values())}
