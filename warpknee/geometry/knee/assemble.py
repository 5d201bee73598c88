"""Assemble the parametric knee's blocks into one mesh with named sets (mm)."""

from __future__ import annotations

import math

import numpy as np

from warpknee.geometry.knee.blocks import Block
from warpknee.geometry.knee.dimensions import KneeSpec
from warpknee.geometry.knee.parts import femoral_condyle, meniscus, patella_cartilage, tibial_plateau, trochlea
from warpknee.geometry.mesh import HexMesh

PARTS = (
    "femoral cartilage medial",
    "femoral cartilage lateral",
    "trochlear cartilage",
    "tibial cartilage medial",
    "tibial cartilage lateral",
    "meniscus medial",
    "meniscus lateral",
    "patellar cartilage",
)


def generate_blocks(spec: KneeSpec) -> tuple[dict[str, Block], dict]:
    """The eight parts, and facts about their placement (plateau heights, meniscus footprints)."""
    d, res = spec.dimensions, spec.resolution
    h, fr = res.element_size, res.cartilage_fractions
    blocks: dict[str, Block] = {}
    blocks["femoral cartilage medial"] = femoral_condyle(d, -1, h, fr)
    blocks["femoral cartilage lateral"] = femoral_condyle(d, +1, h, fr)
    blocks["trochlear cartilage"] = trochlea(d, h, fr)
    info: dict = {"plateaus": {}}
    for side, name in ((-1, "medial"), (+1, "lateral")):
        condyle = blocks[f"femoral cartilage {name}"]
        femur = (condyle.points, condyle.surfaces["articular"])
        tib, plateau = tibial_plateau(d, side, h, fr, femur)
        blocks[f"tibial cartilage {name}"] = tib
        blocks[f"meniscus {name}"] = meniscus(d, plateau, femur, h, res.meniscus_radial, res.meniscus_layers)
        info["plateaus"][name] = plateau
    blocks["patellar cartilage"] = patella_cartilage(d, h, fr)
    return blocks, info


def _covered(points: np.ndarray, plateau, footprint) -> np.ndarray:
    """Plateau nodes under a meniscus: inside its C (angle) and outside its inner edge."""
    alpha, width = footprint
    a, b = 0.5 * plateau.ap, 0.5 * plateau.ml
    x, z = points[:, 0], points[:, 2] - plateau.zc
    ang = np.arctan2(z / b, x / a)
    rel = np.mod(ang - alpha[0], 2 * math.pi)
    span = alpha[-1] - alpha[0]
    inside_c = rel <= span
    w = np.interp(rel, alpha - alpha[0], width)
    inner = np.hypot((a - w) * np.cos(ang), (b - w) * np.sin(ang))
    return inside_c & (np.hypot(x, z) >= inner - 1e-9)


def assemble(spec: KneeSpec) -> tuple[HexMesh, dict]:
    """One mesh of all parts with element sets per part (and zone / horn), node sets (bone-side
    nodes, horn ends, covered/uncovered plateau nodes) and articular surfaces."""
    blocks, info = generate_blocks(spec)
    pts, hexes = [], []
    node_sets: dict[str, np.ndarray] = {}
    element_sets: dict[str, np.ndarray] = {}
    surfaces: dict[str, np.ndarray] = {}
    layers: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    n_off = e_off = 0
    for name in PARTS:
        b = blocks[name]
        pts.append(b.points)
        hexes.append(b.hexes + n_off)
        element_sets[name] = np.arange(e_off, e_off + len(b.hexes), dtype=np.int32)
        for g, ids in b.node_groups.items():
            node_sets[f"{name} {g}"] = (ids + n_off).astype(np.int32)
        for g, ids in b.element_groups.items():
            element_sets[f"{name} {g}"] = (ids + e_off).astype(np.int32)
        for s, quads in b.surfaces.items():
            surfaces[f"{name} {s}"] = (quads + n_off).astype(np.int32)
        layers[name] = (b.layers + e_off, b.normals)
        if name.startswith("meniscus"):
            info.setdefault("circumferential", {})[name] = b.circumferential
        n_off += len(b.points)
        e_off += len(b.hexes)
    points = np.vstack(pts)
    mesh = HexMesh(points, np.vstack(hexes), node_sets, element_sets, surfaces)
    for side in ("medial", "lateral"):
        art = np.unique(surfaces[f"tibial cartilage {side} articular"])
        cov = _covered(points[art], info["plateaus"][side], blocks[f"meniscus {side}"].footprint)
        mesh.node_sets[f"tibial plateau {side} covered"] = art[cov].astype(np.int32)
        mesh.node_sets[f"tibial plateau {side} uncovered"] = art[~cov].astype(np.int32)
    info["layers"] = layers
    return mesh, info
