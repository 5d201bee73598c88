"""Mesh checks: scaled Jacobians, watertightness, layer thicknesses (mm)."""

from __future__ import annotations

import numpy as np

from warpknee.geometry.mesh import HexMesh

# each VTK hexahedron corner and its three neighbours, in right-handed order
_CORNERS = np.array(
    [[0, 1, 3, 4], [1, 2, 0, 5], [2, 3, 1, 6], [3, 0, 2, 7], [4, 7, 5, 0], [5, 4, 6, 1], [6, 5, 7, 2], [7, 6, 4, 3]]
)


def scaled_jacobians(mesh: HexMesh, elements: np.ndarray | None = None) -> np.ndarray:
    """Smallest corner scaled Jacobian of each element: det(e1, e2, e3) / (|e1||e2||e3|), 1 for a
    cube, <= 0 for a folded or inverted element."""
    hexes = mesh.hexes if elements is None else mesh.hexes[elements]
    x = mesh.points[hexes]
    out = np.full(len(hexes), np.inf)
    for c, a, b, d in _CORNERS:
        e1, e2, e3 = x[:, a] - x[:, c], x[:, b] - x[:, c], x[:, d] - x[:, c]
        det = np.einsum("ij,ij->i", np.cross(e1, e2), e3)
        scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1) * np.linalg.norm(e3, axis=1)
        out = np.minimum(out, det / scale)
    return out


def open_edges(mesh: HexMesh, elements: np.ndarray) -> int:
    """Boundary edges of a part not shared by exactly two of its boundary faces (0: watertight)."""
    sub = HexMesh(mesh.points, mesh.hexes[elements])
    faces, _ = sub.boundary_faces()
    edges = np.sort(np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.sum(counts != 2))


def layer_thicknesses(mesh: HexMesh, layers: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Height (mm) along the column normal of each element of a layered part, (n_layers, n_columns)."""
    x = mesh.points[mesh.hexes[layers]]  # (k, c, 8, 3)
    h = np.abs(np.einsum("kcj,cj->kc", x[:, :, 4:].mean(axis=2) - x[:, :, :4].mean(axis=2), normals))
    return h
