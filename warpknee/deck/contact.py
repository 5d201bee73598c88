"""Deck tables for contact pairs (docs/decks.md)."""

from __future__ import annotations

from dataclasses import dataclass

from warpknee.deck.errors import DeckError
from warpknee.deck.reader import Table
from warpknee.fe.contact import FORMULATIONS
from warpknee.geometry.mesh import HexMesh


@dataclass
class ContactPairSpec:
    name: str
    surfaces: tuple[str, str]
    penalty_factor: float
    modulus: float
    gap_tolerance: float
    max_augmentations: int
    two_pass: bool
    search_distance: float | None
    regions: dict[str, str]  # region name -> node set
    formulation: str = "mortar"


def parse_contact(t: Table, mesh: HexMesh) -> list[ContactPairSpec]:
    out = []
    for name, _ in t.items():
        c = t.table(name)
        surfaces = c.raw("surfaces")
        if not (isinstance(surfaces, list) and len(surfaces) == 2 and all(isinstance(s, str) for s in surfaces)):
            raise c.error("surfaces", "expected two surface names")
        for s in surfaces:
            if s not in mesh.surfaces:
                raise c.error("surfaces", f"no such surface {s!r} (have: {', '.join(sorted(mesh.surfaces)) or 'none'})")
        two_pass = c.raw("two_pass", False)
        if not isinstance(two_pass, bool):
            raise c.error("two_pass", "expected true or false")
        search = c.number("search_distance", 0.0, min_value=0.0)
        formulation = c.raw("formulation", "mortar")
        if formulation not in FORMULATIONS:
            raise c.error("formulation", f"expected one of {', '.join(FORMULATIONS)}")
        regions = c.raw("regions", {})
        if not isinstance(regions, dict) or any(not isinstance(v, str) for v in regions.values()):
            raise c.error("regions", "expected a table of region name = node set name")
        for rname, ns in regions.items():
            if ns not in mesh.node_sets:
                raise DeckError(c.file, f"{c.key('regions')}.{rname}", ns, "no such node set")
        out.append(
            ContactPairSpec(
                name,
                (surfaces[0], surfaces[1]),
                c.number("penalty_factor", 10.0, positive=True),
                c.number("modulus", positive=True),
                c.number("gap_tolerance", 1e-3, positive=True),
                c.integer("max_augmentations", 10, 0),
                two_pass,
                search or None,
                dict(regions),
                formulation,
            )
        )
        c.finish()
    if len({s for p in out for s in p.surfaces}) < 2 * len(out):
        raise DeckError(t.file, t.path or "contact", None, "a surface may belong to one contact pair only")
    return out
