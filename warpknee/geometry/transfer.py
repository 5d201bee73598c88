"""Nodal fields carried from one hexahedral mesh onto the nodes of another that fills the same
region (mm): a knee solved at one resolution gives the start of the same knee at another.

Each target node is located in the source mesh (its natural coordinates in the source
hexahedron that holds it, or, outside the source's facetted boundary, in the one it lies
closest outside of) and the source's nodal values are interpolated with that hexahedron's
trilinear shape functions. Trilinear interpolation reproduces any field linear in space,
so a rigid motion or a homogeneous strain carries over exactly, also where a node of a curved
boundary lies a little outside the coarser source (the shape functions extrapolate it, up to
``reach`` natural units out). Where the two meshes' shapes differ by more (the reduced knee's
meniscus wedges at 3 and 2.4 mm: nodes up to 1.5 units out), extrapolating a curved field that
far can overshoot, so the value there is the one ``reach`` out along the same line."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

# natural coordinates of a VTK-ordered hexahedron's nodes (kernels.hex8.node_natural)
NODE_NATURAL = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=np.float64,
)


def shape_functions(xi: np.ndarray) -> np.ndarray:
    """Trilinear shape functions N_a(xi), (k, 8), at natural points ``xi`` (k, 3)."""
    return 0.125 * np.prod(1.0 + NODE_NATURAL[None, :, :] * xi[:, None, :], axis=2)


def shape_gradients(xi: np.ndarray) -> np.ndarray:
    """dN_a / dxi_j, (k, 8, 3), at natural points ``xi`` (k, 3)."""
    f = 1.0 + NODE_NATURAL[None, :, :] * xi[:, None, :]  # (k, 8, 3): the three linear factors
    out = np.empty_like(f)
    out[..., 0] = NODE_NATURAL[None, :, 0] * f[..., 1] * f[..., 2]
    out[..., 1] = NODE_NATURAL[None, :, 1] * f[..., 0] * f[..., 2]
    out[..., 2] = NODE_NATURAL[None, :, 2] * f[..., 0] * f[..., 1]
    return 0.125 * out


def natural_coordinates(corners: np.ndarray, x: np.ndarray, iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Natural coordinates of points ``x`` (k, 3) in hexahedra with corners ``corners`` (k, 8, 3),
    by Newton on X(xi) = x, and the distance (mm) left between X(xi) and x. Points outside a
    hexahedron get coordinates beyond +-1 (kept within +-4: further out is another element's)."""
    xi = np.zeros_like(x)
    for _ in range(iterations):
        r = np.einsum("ka,kai->ki", shape_functions(xi), corners) - x
        jac = np.einsum("kai,kaj->kij", corners, shape_gradients(xi))  # dX_i / dxi_j
        xi = np.clip(xi - np.linalg.solve(jac, r[..., None])[..., 0], -4.0, 4.0)
    miss = np.linalg.norm(np.einsum("ka,kai->ki", shape_functions(xi), corners) - x, axis=1)
    return xi, miss


@dataclass
class Located:
    """Where target points lie in a source mesh: the source hexahedron of each, its natural
    coordinates there, and how far outside it the point lies (in natural units: 0 inside)."""

    elements: np.ndarray
    xi: np.ndarray
    outside: np.ndarray


class HexLocator:
    """Point location in a hexahedral mesh (reference coordinates, mm) among the ``candidates``
    hexahedra whose centroids lie nearest each point."""

    def __init__(self, points: np.ndarray, hexes: np.ndarray, candidates: int = 8) -> None:
        self.points = np.asarray(points, dtype=np.float64)
        self.hexes = np.asarray(hexes, dtype=np.int64)
        if self.hexes.ndim != 2 or self.hexes.shape[1] != 8 or not len(self.hexes):
            raise ValueError(f"a locator needs hexahedra (m, 8), got {self.hexes.shape}")
        self.candidates = int(min(candidates, len(self.hexes)))
        self._tree = cKDTree(self.points[self.hexes].mean(axis=1))

    def locate(self, x: np.ndarray) -> Located:
        """The hexahedron holding each point of ``x`` (k, 3): of the candidates, the one the point
        lies least far outside (inside: 0), the nearest centroid first among equals."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        _, near = self._tree.query(x, k=self.candidates)
        near = np.asarray(near).reshape(len(x), self.candidates)
        best_e = near[:, 0].copy()
        best_xi = np.zeros_like(x)
        best_out = np.full(len(x), np.inf)
        for c in range(self.candidates):
            e = near[:, c]
            xi, miss = natural_coordinates(self.points[self.hexes[e]], x)
            out = np.maximum(np.abs(xi).max(axis=1) - 1.0, 0.0)
            out[miss > 1e-6 * (1.0 + np.abs(x).max(axis=1))] = np.inf  # Newton did not find it there
            better = out < best_out - 1e-12
            best_e[better], best_xi[better], best_out[better] = e[better], xi[better], out[better]
        return Located(best_e, best_xi, best_out)

    def interpolate(self, values: np.ndarray, at: Located, reach: float = 0.25) -> np.ndarray:
        """The source's nodal ``values`` (n_source_nodes, ...) at located points; outside their
        hexahedra, extrapolated at most ``reach`` natural units out."""
        values = np.asarray(values, dtype=np.float64)
        n = shape_functions(np.clip(at.xi, -1.0 - reach, 1.0 + reach))  # (k, 8)
        return np.einsum("ka,ka...->k...", n, values[self.hexes[at.elements]])


def nearest_average(source: np.ndarray, values: np.ndarray, target: np.ndarray, k: int = 4) -> np.ndarray:
    """``values`` at the ``source`` points (n, 3) carried to the ``target`` points by the inverse-
    distance mean of the ``k`` nearest: for fields given only on points of a surface (contact
    pressures on a surface's nodes), where no cell structure ties the two sets together."""
    source = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    target = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    values = np.asarray(values, dtype=np.float64)
    if not len(source):
        return np.zeros((len(target),) + values.shape[1:])
    k = int(min(k, len(source)))
    dist, idx = cKDTree(source).query(target, k=k)
    dist, idx = np.asarray(dist).reshape(len(target), k), np.asarray(idx).reshape(len(target), k)
    w = 1.0 / np.maximum(dist, 1e-9)
    w /= w.sum(axis=1, keepdims=True)
    return np.einsum("tk,tk...->t...", w, values[idx])
