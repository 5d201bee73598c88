"""Deck tables for fibril families, membranes and generated networks (docs/decks.md)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from warpknee.deck.errors import DeckError
from warpknee.deck.reader import Table
from warpknee.geometry.mesh import HEX_FACES, HexMesh
from warpknee.geometry.networks import cartilage_network, circumferential_field, meniscus_network, slab_layers
from warpknee.model.fibrils import TYPE_I, TYPE_II, FibrilLaw, HexFibrils, Membranes

LAWS = {"type-I": TYPE_I, "type-II": TYPE_II}


@dataclass
class FibrilSpec:
    families: list[HexFibrils] = field(default_factory=list)
    membranes: list[Membranes] = field(default_factory=list)


def _law(t: Table) -> FibrilLaw:
    base = LAWS[t.string("law", "type-II", choices=tuple(LAWS))]
    try:
        return FibrilLaw(t.number("modulus", base.modulus), t.number("transition_strain", base.transition_strain))
    except ValueError as exc:
        raise DeckError(t.file, t.path, t.data, str(exc)) from None


def _elements(t: Table, mesh: HexMesh) -> np.ndarray:
    es = t.string("elements", "all")
    if es not in mesh.element_sets:
        raise t.error("elements", "no such element set")
    return mesh.element_sets[es]


def faces_in_node_set(mesh: HexMesh, nodes: np.ndarray) -> np.ndarray:
    """Every hexahedron face (boundary or interior, once each) with its four nodes in ``nodes``."""
    faces = mesh.hexes[:, HEX_FACES].reshape(-1, 4)
    inside = np.zeros(mesh.n_nodes, dtype=bool)
    inside[nodes] = True
    faces = faces[inside[faces].all(axis=1)]
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    return faces[np.sort(first)]


def parse_fibrils(top: Table, mesh: HexMesh) -> FibrilSpec:
    spec = FibrilSpec()
    for t in top.tables("fibrils"):
        name = t.string("name", t.path)
        kind = t.string("kind", choices=("fixed", "principal"))
        direction = t.vector("direction") if kind == "fixed" else None
        try:
            spec.families.append(
                HexFibrils(name, _elements(t, mesh), kind, t.number("volume_fraction"), _law(t), directions=direction)
            )
        except ValueError as exc:
            raise DeckError(t.file, t.path, t.data, str(exc)) from None
        t.finish()
    for t in top.tables("membranes"):
        name = t.string("name", t.path)
        ns = t.string("nodes")
        if ns not in mesh.node_sets:
            raise t.error("nodes", "no such node set")
        quads = faces_in_node_set(mesh, mesh.node_sets[ns])
        if len(quads) == 0:
            raise t.error("nodes", "no element face has all four nodes in this set")
        kind = t.string("kind", choices=("fixed", "uniform"))
        direction = t.vector("direction") if kind == "fixed" else None
        try:
            spec.membranes.append(
                Membranes(name, quads, kind, t.number("thickness", positive=True), _law(t), directions=direction)
            )
        except ValueError as exc:
            raise DeckError(t.file, t.path, t.data, str(exc)) from None
        t.finish()
    for t in top.tables("networks"):
        kind = t.string("type", choices=("cartilage", "meniscus"))
        elems = _elements(t, mesh)
        law = _law(t)
        if kind == "cartilage":
            normal = t.vector("normal")
            try:
                fams, mems = cartilage_network(
                    mesh, slab_layers(mesh, normal, elems), law, name=t.string("name", "cartilage")
                )
            except ValueError as exc:
                raise DeckError(t.file, t.path, t.data, str(exc)) from None
        else:
            axis = t.vector("axis")
            centre = t.vector("centre")
            circ = circumferential_field(mesh.centroids()[elems], centre, axis)
            surfaces, thick = [], []
            for sname in t.raw("surfaces", []):
                if sname not in mesh.surfaces:
                    raise t.error("surfaces", f"no such surface {sname!r}")
                quads = mesh.surfaces[sname]
                surfaces.append(quads)
                thick.append(np.full(len(quads), t.number("surface_layer_thickness", positive=True)))
            fams, mems = meniscus_network(
                mesh, elems, circ, axis, surfaces, thick, law, name=t.string("name", "meniscus")
            )
        t.finish()
        spec.families += fams
        spec.membranes += mems
    return spec
