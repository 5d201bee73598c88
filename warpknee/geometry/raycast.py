"""Distances along rays to a quad surface (through a ``wp.Mesh`` of its triangles)."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpknee.kernels import raycast as kr


def _quad_mesh(points: np.ndarray, quads: np.ndarray, device: str) -> wp.Mesh:
    """A ``wp.Mesh`` of the quads' triangles (each quad split along its 0-2 diagonal)."""
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]).astype(np.int32)
    return wp.Mesh(
        points=wp.array(points.astype(np.float32), dtype=wp.vec3, device=device),
        indices=wp.array(tri.ravel(), dtype=wp.int32, device=device),
    )


def ray_distances(
    points: np.ndarray,
    quads: np.ndarray,
    origins: np.ndarray,
    directions: np.ndarray,
    max_distance: float = 1e4,
    device: str = "cpu",
) -> np.ndarray:
    """Distance (mm) from each origin along its direction to the surface; NaN where it misses."""
    mesh = _quad_mesh(points, quads, device)
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    d = np.broadcast_to(d / np.linalg.norm(d, axis=1)[:, None], (len(origins), 3))
    out = wp.zeros(len(origins), dtype=wp.float32, device=device)
    wp.launch(
        kr.ray_distances,
        dim=len(origins),
        inputs=[
            mesh.id,
            wp.array(np.asarray(origins, np.float32), dtype=wp.vec3, device=device),
            wp.array(np.ascontiguousarray(d, np.float32), dtype=wp.vec3, device=device),
            float(max_distance),
            out,
        ],
        device=device,
    )
    t = out.numpy().astype(float)
    return np.where(t < 0, np.nan, t)


def signed_distances(
    points: np.ndarray, quads: np.ndarray, queries: np.ndarray, max_distance: float = 1e4, device: str = "cpu"
) -> np.ndarray:
    """Distance (mm) from each query point to the closed, outward-oriented quad surface
    ``quads`` over ``points``: negative inside the volume it bounds, ``max_distance`` where no
    face lies within it."""
    mesh = _quad_mesh(points, quads, device)
    q = np.ascontiguousarray(np.asarray(queries, dtype=np.float32).reshape(-1, 3))
    out = wp.zeros(len(q), dtype=wp.float32, device=device)
    wp.launch(
        kr.signed_distances,
        dim=len(q),
        inputs=[mesh.id, wp.array(q, dtype=wp.vec3, device=device), float(max_distance), out],
        device=device,
    )
    return out.numpy().astype(float)
