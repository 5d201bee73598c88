"""Frictionless surface-to-surface contact pairs with augmented-Lagrangian enforcement.

A pair has two surfaces of outward-oriented quads. The slave surface searches the master (a
``wp.Mesh``, refit to the current configuration before every search) for closest triangles;
see ``contact_passes`` for the two formulations (mortar-type weighted gaps, the default, and
node-to-surface). With ``two_pass`` each surface is the slave in turn and each pass carries
half the force; a rigid master (nodes tied to a body) makes it a single pass. After a
converged Newton solve the multipliers are updated until the largest penetration is below
``gap_tolerance`` (mm). Pressure at a node is its contact force over its tributary area.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from warpknee.fe.contact_passes import ContactPass, MortarPass, node_points
from warpknee.fe.contact_surface import ContactSurface, SurfaceError, check_surface

__all__ = ["ContactOptions", "ContactPair", "ContactSet", "ContactSurface", "SurfaceError", "check_surface"]

FORMULATIONS = ("mortar", "node-to-surface")


@dataclass
class ContactOptions:
    penalty_factor: float = 10.0
    modulus: float = 10.0  # MPa, scales the penalty
    gap_tolerance: float = 1e-3  # mm
    max_augmentations: int = 10
    search_distance: float | None = None  # mm; default 2 x the larger mean edge length
    two_pass: bool = False
    formulation: str = "mortar"
    # mm of gap over which a point's pressure rises smoothly from zero at first touch (0: the
    # plain kink). It keeps Newton from cycling when a soft sliding mode moves points across the
    # edge of a contact patch; above the band the law is unchanged.
    smoothing: float = 0.0
    # mortar: the slave's boundary nodes take their multipliers from interior neighbours
    # (contact_passes.boundary_merge) instead of carrying constraints of their own
    merge_boundary: bool = False
    # mortar: tangent blocks by forward differences of each segment's forces, which include how
    # the overlap polygons move as the surfaces slide (the analytic blocks hold them fixed)
    overlap_tangent: bool = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.smoothing) and self.smoothing >= 0.0):
            raise ValueError(f"contact smoothing must be a gap >= 0 mm, got {self.smoothing!r}")
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"contact formulation {self.formulation!r}: expected one of {', '.join(FORMULATIONS)}")


class ContactPair:
    """A frictionless pair. The first surface is the slave unless it is rigid; with two passes
    both are. Mortar contact passes the patch test either way; put the finer surface first."""

    def __init__(
        self,
        name: str,
        a: ContactSurface,
        b: ContactSurface,
        options: ContactOptions,
        rigid: tuple[bool, bool] = (False, False),
    ) -> None:
        """``rigid``: whether all nodes of a, b follow rigid bodies (a rigid surface is never the
        slave)."""
        self.name, self.a, self.b, self.options = name, a, b, options
        if all(rigid):
            raise ValueError(f"contact pair {name}: both surfaces are rigid")
        two = options.two_pass and not any(rigid)
        slave, master = (b, a) if rigid[0] else (a, b)
        self.passes = [self._pass(slave, master, 0.5 if two else 1.0)]
        if two:
            self.passes.append(self._pass(b, a, 0.5))
        self.search = options.search_distance or 2.0 * max(a.edge_length, b.edge_length)

    def _pass(self, slave: ContactSurface, master: ContactSurface, weight: float):
        o = self.options
        if o.formulation == "mortar":
            return MortarPass(
                slave,
                master,
                weight,
                o.penalty_factor,
                o.modulus,
                smoothing=o.smoothing,
                merge_boundary=o.merge_boundary,
                overlap_tangent=o.overlap_tangent,
            )
        return ContactPass(slave, master, weight, o.penalty_factor, o.modulus, node_points(slave), o.smoothing)

    def evaluate(self, x_ref: wp.array, disp: wp.array, want_tangent: bool = True, search: bool = True) -> None:
        """Forces (and blocks if ``want_tangent``) at ``disp``; ``search`` False integrates the
        segments of the last search again (mortar passes; the others always search)."""
        if search:
            self.a.refit(x_ref, disp)
            self.b.refit(x_ref, disp)
        for p in self.passes:
            p.evaluate(x_ref, disp, self.search, want_tangent, search)

    def penetration(self) -> float:
        """Largest penetration (mm) where force is carried."""
        return max(p.penetration() for p in self.passes)

    def augment(self) -> None:
        for p in self.passes:
            p.augment()

    def nodal_forces(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per surface: (global node ids, contact force on each node (N), (n, 3)) from all passes."""
        out = {}
        cells = [p.cells(want_tangent=False) for p in self.passes]
        for s in (self.a, self.b):
            f = np.zeros((len(s.nodes), 3))
            for conn, fe, _ in cells:
                local = np.searchsorted(s.nodes, conn.ravel())
                inside = (local < len(s.nodes)) & (s.nodes[np.minimum(local, len(s.nodes) - 1)] == conn.ravel())
                # fe is the internal-force share; the force contact exerts on the node is its opposite
                np.add.at(f, local[inside], -fe.reshape(-1, 3)[inside])
            out[s.name] = (s.nodes, f)
        return out

    def nodal_pressure(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per surface: (global node ids, pressure in MPa: nodal force over tributary area)."""
        surfaces = {self.a.name: self.a, self.b.name: self.b}
        return {
            n: (nodes, np.linalg.norm(f, axis=1) / surfaces[n].node_area)
            for n, (nodes, f) in self.nodal_forces().items()
        }

    def report(self, regions: dict[str, dict[str, np.ndarray]] | None = None) -> dict:
        """Force on the first surface (N), contact area (mm^2), peak and mean pressure (MPa), for
        the pair, per surface and per region.

        regions: {surface name: {region name: boolean mask over that surface's nodes}}.
        """
        forces = self.nodal_forces()
        surfaces = {self.a.name: self.a, self.b.name: self.b}
        per_surface = {}
        for name, (_, f) in forces.items():
            s = surfaces[name]
            per_surface[name] = (np.linalg.norm(f, axis=1) / s.node_area, s.node_area, f)
        total = forces[self.a.name][1].sum(axis=0)
        out = _summary(*per_surface[self.a.name])
        out["force_N"] = total.tolist()
        out["force_magnitude_N"] = float(np.linalg.norm(total))
        if out["area_mm2"] > 0:
            out["mean_MPa"] = out["force_magnitude_N"] / out["area_mm2"]
        out["surfaces"] = {n: _summary(*v) for n, v in per_surface.items()}
        if regions:
            out["regions"] = {}
            for sname, masks in regions.items():
                pr, ar, f = per_surface[sname]
                out["regions"][sname] = {
                    r: _summary(pr[m], ar[m], f[m])
                    for r, m in ((r, np.asarray(m, dtype=bool)) for r, m in masks.items())
                }
        return out


def _summary(pressure: np.ndarray, area: np.ndarray, force: np.ndarray) -> dict:
    """Area in contact, peak and mean pressure, resultant force of a set of surface nodes."""
    on = pressure > 0
    a = float(area[on].sum())
    resultant = force.sum(axis=0) if len(force) else np.zeros(3)
    return {
        "area_mm2": a,
        "peak_MPa": float(pressure.max(initial=0.0)),
        "mean_MPa": float((pressure[on] * area[on]).sum() / a) if a > 0 else 0.0,
        "nodes_in_contact": int(on.sum()),
        "force_N": float(np.linalg.norm(resultant)),
        "force_vector_N": resultant.tolist(),
    }


class ContactSet:
    """All pairs as one dynamic family: its cells change with every search."""

    dynamic = True

    def __init__(self, pairs: list[ContactPair]) -> None:
        self.pairs = pairs

    @property
    def passes(self) -> list:
        return [p for pair in self.pairs for p in pair.passes]

    def candidate_conn(self, points: np.ndarray) -> np.ndarray:
        """(slave node, master node) pairs within reach, to seed the matrix pattern so that the
        cells found by later searches rarely need a new pattern."""
        from scipy.spatial import cKDTree

        pairs = []
        for pair in self.pairs:
            for p in pair.passes:
                tree = cKDTree(points[p.master.nodes])
                reach = pair.search + 2.0 * p.master.edge_length + p.slave.edge_length
                near = tree.query_ball_point(points[p.slave.nodes], r=reach)
                for s, idx in zip(p.slave.nodes, near, strict=True):
                    pairs.extend((s, m) for m in p.master.nodes[np.asarray(idx, dtype=np.int64)])
        return np.array(pairs, dtype=np.int32).reshape(-1, 2)

    def penetration(self) -> float:
        return max((pair.penetration() for pair in self.pairs), default=0.0)

    def augment(self) -> None:
        for pair in self.pairs:
            pair.augment()

    def evaluate(self, x_ref: wp.array, disp: wp.array, want_tangent: bool = True, search: bool = True) -> None:
        for pair in self.pairs:
            pair.evaluate(x_ref, disp, want_tangent, search)

    def local(self, want_tangent: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Active cells (m, k), their local forces (m, k, 3) and blocks (m, k*k, 3, 3) (None
        unless ``want_tangent``); cells of narrower passes are padded with their first node and
        zeros."""
        cells = [p.cells(want_tangent) for p in self.passes]
        k = max(p.width for p in self.passes)
        conns, fes, kes = [], [], []
        for (conn, fe, ke), p in zip(cells, self.passes, strict=True):
            w = p.width
            if w == k:
                conns.append(conn)
                fes.append(fe)
                kes.append(ke)
                continue
            c = np.repeat(conn[:, :1], k, axis=1)
            c[:, :w] = conn
            f = np.zeros((len(conn), k, 3))
            f[:, :w] = fe
            conns.append(c)
            fes.append(f)
            if want_tangent:
                b = np.zeros((len(conn), k, k, 3, 3))
                b[:, :w, :w] = ke.reshape(len(conn), w, w, 3, 3)
                kes.append(b.reshape(len(conn), k * k, 3, 3))
        return np.concatenate(conns), np.concatenate(fes), np.concatenate(kes) if want_tangent else None
