"""Structured hexahedral mesh generators."""

from __future__ import annotations

import numpy as np

from warpknee.geometry.mesh import HexMesh


def box_mesh(
    size: tuple[float, float, float],
    divisions: tuple[int, int, int],
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    distortion: float = 0.0,
    seed: int = 0,
) -> HexMesh:
    """A box of ``size`` (mm) split into ``divisions`` hexahedra.

    ``distortion`` moves interior nodes randomly by up to that fraction of the local element
    size (boundary nodes stay on their faces, moving only within them). Up to about 0.25 every
    element stays valid; larger values may fold an element corner, which the solver reports.
    """
    nx, ny, nz = (int(d) for d in divisions)
    if min(nx, ny, nz) < 1:
        raise ValueError(f"box divisions must be positive integers, got {divisions!r}")
    if min(size) <= 0:
        raise ValueError(f"box size must be positive, got {size!r}")
    if not 0.0 <= distortion < 0.5:
        raise ValueError(f"box distortion must lie in [0, 0.5), got {distortion!r}")
    axes = [np.linspace(o, o + s, n + 1) for o, s, n in zip(origin, size, (nx, ny, nz))]
    gx, gy, gz = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    if distortion > 0.0:
        rng = np.random.default_rng(seed)
        h = np.array([s / n for s, n in zip(size, (nx, ny, nz))])
        shift = rng.uniform(-distortion, distortion, pts.shape) * h
        idx = np.stack(np.meshgrid(*[np.arange(n + 1) for n in (nx, ny, nz)], indexing="ij"), -1)
        idx = idx.reshape(-1, 3)
        on_min = idx == 0
        on_max = idx == np.array([nx, ny, nz])
        shift[on_min | on_max] = 0.0
        pts = pts + shift

    def nid(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    hexes = np.stack(
        [
            nid(i, j, k),
            nid(i + 1, j, k),
            nid(i + 1, j + 1, k),
            nid(i, j + 1, k),
            nid(i, j, k + 1),
            nid(i + 1, j, k + 1),
            nid(i + 1, j + 1, k + 1),
            nid(i, j + 1, k + 1),
        ],
        axis=1,
    )
    return HexMesh(pts, hexes.astype(np.int32))
