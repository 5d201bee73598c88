"""Hexahedral meshes with named node sets, element sets and surfaces (mm)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Faces of a VTK-ordered hexahedron, each counter-clockwise seen from outside.
HEX_FACES = np.array(
    [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [0, 4, 7, 3], [1, 2, 6, 5]],
    dtype=np.int32,
)

# a reflection turns a hexahedron inside out; this order (the bottom and top faces each read
# the other way round) turns it back
MIRRORED_HEX_ORDER = np.array([0, 3, 2, 1, 4, 7, 6, 5])


def mirrored_quads(quads: np.ndarray) -> np.ndarray:
    """Quads (f, 4) of a reflected mesh, read the other way round to keep their orientation."""
    return np.asarray(quads)[:, [0, 3, 2, 1]]


@dataclass
class HexMesh:
    """Nodes (n, 3) in mm, hexahedra (m, 8) in VTK order, and named sets.

    ``surfaces`` maps a name to an (f, 4) array of node ids of outward-oriented boundary quads.
    """

    points: np.ndarray
    hexes: np.ndarray
    node_sets: dict[str, np.ndarray] = field(default_factory=dict)
    element_sets: dict[str, np.ndarray] = field(default_factory=dict)
    surfaces: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.points = np.ascontiguousarray(self.points, dtype=np.float64)
        self.hexes = np.ascontiguousarray(self.hexes, dtype=np.int32)
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"mesh points must have shape (n, 3), got {self.points.shape}")
        if self.hexes.ndim != 2 or self.hexes.shape[1] != 8:
            raise ValueError(f"mesh hexahedra must have shape (m, 8), got {self.hexes.shape}")
        if self.hexes.size and (self.hexes.min() < 0 or self.hexes.max() >= len(self.points)):
            raise ValueError("mesh hexahedra reference node ids outside the node array")
        self.element_sets.setdefault("all", np.arange(len(self.hexes), dtype=np.int32))
        self.node_sets.setdefault("all", np.arange(len(self.points), dtype=np.int32))

    @property
    def n_nodes(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_elements(self) -> int:
        return int(self.hexes.shape[0])

    def centroids(self) -> np.ndarray:
        return self.points[self.hexes].mean(axis=1)

    def boundary_faces(self) -> np.ndarray:
        """All boundary quads (f, 4), outward oriented, with the owning element (f,)."""
        faces = self.hexes[:, HEX_FACES].reshape(-1, 4)
        owner = np.repeat(np.arange(self.n_elements, dtype=np.int32), 6)
        key = np.sort(faces, axis=1)
        _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        once = counts[inverse.ravel()] == 1
        return faces[once], owner[once]

    def mirrored(self) -> HexMesh:
        """The mesh reflected through the sagittal plane (z -> -z): a right knee's mesh becomes
        a left one's. Each hexahedron's and quad's node order is reversed about its first node
        so that Jacobians stay positive and surfaces outward; node and element ids, and so every
        set, are unchanged."""
        points = self.points * np.array([1.0, 1.0, -1.0])
        return HexMesh(
            points,
            self.hexes[:, MIRRORED_HEX_ORDER],
            {k: v.copy() for k, v in self.node_sets.items()},
            {k: v.copy() for k, v in self.element_sets.items()},
            {k: mirrored_quads(v) for k, v in self.surfaces.items()},
        )

    def surface_from_nodes(self, nodes: np.ndarray) -> np.ndarray:
        """Boundary quads whose four nodes all lie in ``nodes``."""
        faces, _ = self.boundary_faces()
        inside = np.zeros(self.n_nodes, dtype=bool)
        inside[np.asarray(nodes, dtype=np.int64)] = True
        return faces[inside[faces].all(axis=1)]
