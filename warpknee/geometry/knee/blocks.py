"""Structured hexahedral blocks: a layer extruded from a gridded surface (cartilage) and a
swept cross-section (menisci). Lengths in mm."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpknee.geometry.mesh import HEX_FACES


@dataclass
class Block:
    """One structured part: nodes (n, 3), hexahedra (m, 8) in VTK order with positive volume,
    and its named node groups (local ids) and element layers.

    layers[k, c]: element of layer k (0 = articular/top) in column c; normals[c]: the column's
    outward normal (from bone towards the articular surface). surfaces: name -> outward quads.
    """

    points: np.ndarray
    hexes: np.ndarray
    layers: np.ndarray
    normals: np.ndarray
    surfaces: dict[str, np.ndarray]
    node_groups: dict[str, np.ndarray]
    element_groups: dict[str, np.ndarray]
    circumferential: np.ndarray | None = None  # (m, 3) per element, menisci
    footprint: tuple | None = None  # menisci: (arc angles, radial widths) of the outline


def grid_hexes(ni: int, nj: int, nk: int) -> np.ndarray:
    """Hexahedra of an (ni+1) x (nj+1) x (nk+1) node grid indexed [i, j, k] (C order): (ni nj nk, 8)."""
    idx = np.arange((ni + 1) * (nj + 1) * (nk + 1)).reshape(ni + 1, nj + 1, nk + 1)
    i, j, k = np.meshgrid(np.arange(ni), np.arange(nj), np.arange(nk), indexing="ij")
    c = [
        idx[i, j, k],
        idx[i + 1, j, k],
        idx[i + 1, j + 1, k],
        idx[i, j + 1, k],
        idx[i, j, k + 1],
        idx[i + 1, j, k + 1],
        idx[i + 1, j + 1, k + 1],
        idx[i, j + 1, k + 1],
    ]
    return np.stack([a.ravel() for a in c], axis=1).astype(np.int32)


def hex_volumes(points: np.ndarray, hexes: np.ndarray) -> np.ndarray:
    """Signed volumes (mm^3) of hexahedra by their six faces' divergence theorem (exact for
    bilinear faces split into triangles about the face centre)."""
    x = points[hexes]
    c = x.mean(axis=1)
    vol = np.zeros(len(hexes))
    for f in HEX_FACES:
        q = x[:, f]
        m = q.mean(axis=1)
        for a in range(4):
            p0, p1 = q[:, a] - c, q[:, (a + 1) % 4] - c
            vol += np.einsum("ij,ij->i", np.cross(p0, p1), m - c) / 6.0
    return vol


def _orient(points: np.ndarray, hexes: np.ndarray) -> np.ndarray:
    """Flip hexahedra (swap bottom and top quads) where the numbering makes them inside out."""
    vol = hex_volumes(points, hexes)
    flip = vol < 0
    out = hexes.copy()
    out[flip] = hexes[flip][:, [4, 5, 6, 7, 0, 1, 2, 3]]
    return out


def extruded_layer(bone: np.ndarray, normal: np.ndarray, thickness: np.ndarray, fractions: np.ndarray) -> Block:
    """A layer on a gridded bone surface.

    bone, normal: (nu+1, nv+1, 3) nodes of the bone surface and unit normals pointing away from
    the bone; thickness: (nu+1, nv+1) mm; fractions: increasing depths from the articular
    surface, 0 ... 1, one more than the element layers (zone boundaries sit on them).
    """
    nu, nv = bone.shape[0] - 1, bone.shape[1] - 1
    fr = np.asarray(fractions, dtype=float)
    nk = len(fr) - 1
    # node layer k at height (1 - fr[nk - k]) * t above the bone: k = 0 bone, k = nk articular
    heights = 1.0 - fr[::-1]
    pts = bone[:, :, None, :] + (heights[None, None, :, None] * thickness[:, :, None, None]) * normal[:, :, None, :]
    points = pts.reshape(-1, 3)
    hexes = _orient(points, grid_hexes(nu, nv, nk))
    ids = np.arange(len(points)).reshape(nu + 1, nv + 1, nk + 1)
    eid = np.arange(nu * nv * nk).reshape(nu, nv, nk)
    layers = np.stack([eid[:, :, nk - 1 - k].ravel() for k in range(nk)])  # 0 = articular
    col_normal = normal[:-1, :-1] + normal[1:, :-1] + normal[1:, 1:] + normal[:-1, 1:]
    col_normal = (col_normal / np.linalg.norm(col_normal, axis=2)[:, :, None]).reshape(-1, 3)
    top = ids[:, :, nk]
    bottom = ids[:, :, 0]
    block = Block(points, hexes, layers, col_normal, {}, {"bone": bottom.ravel(), "articular": top.ravel()}, {})
    block.surfaces["articular"] = outward_quads(block, top)
    block.surfaces["bone"] = outward_quads(block, bottom)
    return block


def outward_quads(block: Block, grid: np.ndarray) -> np.ndarray:
    """Quads of a node grid (a, b) lying on the block's boundary, oriented outward."""
    q = np.stack([grid[:-1, :-1], grid[1:, :-1], grid[1:, 1:], grid[:-1, 1:]], axis=-1).reshape(-1, 4)
    faces = block.hexes[:, HEX_FACES].reshape(-1, 4)
    owner_faces = {tuple(sorted(f)): f for f in faces.tolist()}
    out = []
    for quad in q.tolist():
        f = owner_faces.get(tuple(sorted(quad)))
        if f is None:
            raise ValueError("outward_quads: a grid quad is not a face of the block")
        out.append(f)
    return np.array(out, dtype=np.int32)


def swept_block(points_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and positively oriented hexahedra of a node grid (ni+1, nj+1, nk+1, 3)."""
    ni, nj, nk = (s - 1 for s in points_grid.shape[:3])
    points = points_grid.reshape(-1, 3)
    return points, _orient(points, grid_hexes(ni, nj, nk))
