"""Contact surfaces: validation, quadrature points, tributary areas and the BVH of each surface."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpknee.kernels import contact as kc


class SurfaceError(ValueError):
    """A contact surface that cannot be used (degenerate, non-manifold, self-intersecting...)."""


def centre_split(local_quads: np.ndarray, n_nodes: int) -> np.ndarray:
    """Four triangles per quad about its centre (vertex n_nodes + f): triangle 4 f + k is
    (node k, node k + 1, centre), the order the contact kernels decode."""
    f = np.repeat(np.arange(len(local_quads)), 4)
    k = np.tile(np.arange(4), len(local_quads))
    return np.stack([local_quads[f, k], local_quads[f, (k + 1) % 4], n_nodes + f], axis=1).astype(np.int32)


def check_surface(name: str, quads: np.ndarray, points: np.ndarray) -> None:
    """Reject degenerate, non-manifold or inconsistently oriented surfaces (by face ids)."""
    if len(quads) == 0:
        raise SurfaceError(f"surface {name}: has no faces")
    x = points[quads]
    area = 0.5 * np.linalg.norm(np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 1]), axis=1)
    scale = np.ptp(points[np.unique(quads)], axis=0).max() or 1.0
    bad = np.flatnonzero(area <= 1e-12 * scale**2)
    if bad.size:
        raise SurfaceError(f"surface {name}: face {bad[0]} has zero area")
    edges = np.stack([quads, np.roll(quads, -1, axis=1)], axis=2).reshape(-1, 2)
    key = np.sort(edges, axis=1)
    uniq, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    if np.any(counts > 2):
        e = uniq[np.argmax(counts > 2)]
        raise SurfaceError(f"surface {name}: edge {tuple(e)} is shared by more than two faces (non-manifold)")
    inv = inv.ravel()
    forward = edges[:, 0] < edges[:, 1]
    shared = counts[inv] == 2
    # a consistently oriented surface runs each shared edge once in each direction
    fw = np.bincount(inv[shared & forward], minlength=len(uniq))
    if np.any(fw[counts == 2] != 1):
        e = uniq[np.flatnonzero((counts == 2) & (fw != 1))[0]]
        raise SurfaceError(f"surface {name}: faces on edge {tuple(e)} have opposite orientations")


def quad_quadrature(x: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss points of bilinear quads x (m, 4, 3): shape values (m, order^2, 4) and weights
    (m, order^2) in mm^2 (reference area element times the Gauss weight)."""
    g, w = np.polynomial.legendre.leggauss(order)
    xi, eta = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    wq = np.outer(w, w).ravel()
    sx = np.array([-1.0, 1.0, 1.0, -1.0])
    sy = np.array([-1.0, -1.0, 1.0, 1.0])
    shape = 0.25 * (1 + np.outer(xi, sx)) * (1 + np.outer(eta, sy))  # (q, 4)
    dxi = 0.25 * np.outer(np.ones_like(xi), sx) * (1 + np.outer(eta, sy))
    deta = 0.25 * (1 + np.outer(xi, sx)) * np.outer(np.ones_like(eta), sy)
    t1 = np.einsum("qa,mai->mqi", dxi, x)
    t2 = np.einsum("qa,mai->mqi", deta, x)
    jac = np.linalg.norm(np.cross(t1, t2), axis=2)
    return np.broadcast_to(shape, (len(x), len(xi), 4)).copy(), jac * wq


class ContactSurface:
    """One surface of a pair: outward quads over global node ids, their triangles (a ``wp.Mesh``)
    and the nodes' tributary areas (mm^2, integral of each node's shape function)."""

    def __init__(self, name: str, quads: np.ndarray, points: np.ndarray, device: str) -> None:
        quads = np.asarray(quads, dtype=np.int32)
        check_surface(name, quads, points)
        self.name = name
        self.quads = quads
        self.nodes, local = np.unique(quads, return_inverse=True)
        self.local_quads = local.reshape(quads.shape).astype(np.int32)
        self.tri = centre_split(self.local_quads, len(self.nodes))
        shape, weight = quad_quadrature(points[quads], 2)
        self.node_area = np.zeros(len(self.nodes))
        np.add.at(self.node_area, self.local_quads.ravel(), np.einsum("mqa,mq->ma", shape, weight).ravel())
        edges = np.linalg.norm(np.diff(points[self.quads[:, [0, 1, 2, 3, 0]]], axis=1), axis=2)
        self.edge_length = float(edges.mean())
        self.device = device
        self.nodes_dev = wp.array(self.nodes.astype(np.int32), dtype=wp.int32, device=device)
        self.tri_dev = wp.array(self.tri, dtype=wp.int32, device=device)
        self.quads_dev = wp.array(quads, dtype=wp.int32, device=device)
        self.local_quads_dev = wp.array(self.local_quads, dtype=wp.int32, device=device)
        vertices = np.vstack([points[self.nodes], points[quads].mean(axis=1)])
        self.positions = wp.array(vertices.astype(np.float32), dtype=wp.vec3, device=device)
        self.mesh = wp.Mesh(points=self.positions, indices=wp.array(self.tri.ravel(), dtype=wp.int32, device=device))
        self._check_self_intersection()

    def _check_self_intersection(self) -> None:
        hits = wp.zeros(len(self.tri), dtype=wp.int32, device=self.device)
        wp.launch(
            kc.edge_hits,
            dim=(len(self.tri), 3),
            inputs=[self.mesh.id, self.tri_dev, self.positions, hits],
            device=self.device,
        )
        bad = np.flatnonzero(hits.numpy())
        if bad.size:
            raise SurfaceError(f"surface {self.name}: self-intersecting near face {bad[0] // 4}")

    def refit(self, x_ref: wp.array, disp: wp.array) -> None:
        """Move the BVH to the current configuration (float32 positions)."""
        inputs = [self.nodes_dev, self.local_quads_dev, x_ref, disp, self.positions]
        wp.launch(kc.surface_positions, dim=len(self.positions), inputs=inputs, device=self.device)
        self.mesh.refit()
