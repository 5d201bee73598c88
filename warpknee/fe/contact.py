"""Frictionless surface-to-surface contact pairs (node-to-surface, two-pass, augmented Lagrangian).

A pair has two surfaces of outward-oriented quads. Each surface in turn is the slave: its nodes
search the other surface (a ``wp.Mesh``, refit before every search) for their closest triangle,
and each pass carries half the force (two-pass averaging). A rigid master (nodes tied to a body)
makes it a single pass. Penalties scale with the slave node's tributary area A:
eps = penalty_factor * modulus / h * A, h = sqrt(A) (N/mm). After a converged Newton solve the
multipliers are updated, lambda <- max(0, lambda - eps g), until the largest penetration is
below ``gap_tolerance`` (mm). Pressure is a node's force over its tributary area.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpknee.kernels import contact as kc


class SurfaceError(ValueError):
    """A contact surface that cannot be used (degenerate, non-manifold, self-intersecting...)."""


@dataclass
class ContactOptions:
    penalty_factor: float = 10.0
    modulus: float = 10.0  # MPa, scales the penalty
    gap_tolerance: float = 1e-3  # mm
    max_augmentations: int = 10
    search_distance: float | None = None  # mm; default 2 x the master's mean edge length
    two_pass: bool = True


def _triangulate(quads: np.ndarray) -> np.ndarray:
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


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


@wp.kernel(enable_backward=False)
def _edge_hits(mesh: wp.uint64, tri: wp.array2d(dtype=wp.int32), pts: wp.array(dtype=wp.vec3),
               hits: wp.array(dtype=wp.int32)):  # fmt: skip
    t, k = wp.tid()
    a = tri[t, k]
    b = tri[t, (k + 1) % 3]
    d = pts[b] - pts[a]
    length = wp.length(d)
    q = wp.mesh_query_ray(mesh, pts[a], d / length, length)
    if q.result and q.t > 1.0e-4 * length and q.t < (1.0 - 1.0e-4) * length:
        f = q.face
        ok = tri[f, 0] != a and tri[f, 1] != a and tri[f, 2] != a and tri[f, 0] != b and tri[f, 1] != b
        if ok and tri[f, 2] != b:
            hits[t] = 1


class ContactSurface:
    """One surface of a pair: quads over global node ids, their triangles and nodal areas."""

    def __init__(self, name: str, quads: np.ndarray, points: np.ndarray, device: str) -> None:
        quads = np.asarray(quads, dtype=np.int32)
        check_surface(name, quads, points)
        self.name = name
        self.quads = quads
        self.nodes, local = np.unique(quads, return_inverse=True)
        self.local_quads = local.reshape(quads.shape).astype(np.int32)
        self.tri = _triangulate(self.local_quads)
        x = points[quads]
        area = 0.5 * np.linalg.norm(np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 1]), axis=1)
        self.node_area = np.zeros(len(self.nodes))
        np.add.at(self.node_area, self.local_quads.ravel(), np.repeat(area / 4.0, 4))
        edges = np.linalg.norm(np.diff(points[self.quads[:, [0, 1, 2, 3, 0]]], axis=1), axis=2)
        self.edge_length = float(edges.mean())
        self.device = device
        self.nodes_dev = wp.array(self.nodes.astype(np.int32), dtype=wp.int32, device=device)
        self.tri_dev = wp.array(self.tri, dtype=wp.int32, device=device)
        self.positions = wp.array(points[self.nodes].astype(np.float32), dtype=wp.vec3, device=device)
        self.mesh = wp.Mesh(points=self.positions, indices=wp.array(self.tri.ravel(), dtype=wp.int32, device=device))
        self._check_self_intersection()

    def _check_self_intersection(self) -> None:
        hits = wp.zeros(len(self.tri), dtype=wp.int32, device=self.device)
        wp.launch(_edge_hits, dim=(len(self.tri), 3), inputs=[self.mesh.id, self.tri_dev, self.positions, hits],
                  device=self.device)  # fmt: skip
        bad = np.flatnonzero(hits.numpy())
        if bad.size:
            raise SurfaceError(f"surface {self.name}: self-intersecting near face {bad[0] // 2}")

    def refit(self, x_ref: wp.array, disp: wp.array) -> None:
        wp.launch(kc.copy_positions, dim=len(self.nodes), inputs=[self.nodes_dev, x_ref, disp, self.positions],
                  device=self.device)  # fmt: skip
        self.mesh.refit()


@dataclass
class ContactPass:
    slave: ContactSurface
    master: ContactSurface
    weight: float
    penalty: wp.array
    multiplier: wp.array
    slaves: wp.array  # the slave surface's node ids
    out: dict = field(default_factory=dict)
    area: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def cell_pressure(self) -> np.ndarray:
        """Pressure (MPa) at the slave nodes: nodal force over tributary area."""
        return self.out["force"].numpy() / self.weight / self.area

    def nodal_pressure(self) -> np.ndarray:
        return self.cell_pressure()


class ContactPair:
    """A frictionless pair; both surfaces slave in turn unless ``rigid_master``."""

    def __init__(self, name: str, a: ContactSurface, b: ContactSurface, options: ContactOptions,
                 rigid_master: bool = False) -> None:  # fmt: skip
        self.name, self.a, self.b, self.options = name, a, b, options
        two = options.two_pass and not rigid_master
        self.passes = [self._pass(a, b, 0.5 if two else 1.0)]
        if two:
            self.passes.append(self._pass(b, a, 0.5))
        self.search = options.search_distance or 2.0 * max(a.edge_length, b.edge_length)

    def _pass(self, slave: ContactSurface, master: ContactSurface, weight: float) -> ContactPass:
        d = slave.device
        n = len(slave.nodes)
        a = slave.node_area
        eps = self.options.penalty_factor * self.options.modulus / np.sqrt(a) * a
        p = ContactPass(slave, master, weight, wp.array(eps, dtype=wp.float64, device=d),
                        wp.zeros(n, dtype=wp.float64, device=d), slave.nodes_dev)  # fmt: skip
        p.area = a
        p.out = {
            "conn": wp.zeros((n, 4), dtype=wp.int32, device=d),
            "fe": wp.zeros((n, 4), dtype=wp.vec3d, device=d),
            "ke": wp.zeros((n, 16), dtype=wp.mat33d, device=d),
            "gap": wp.zeros(n, dtype=wp.float64, device=d),
            "force": wp.zeros(n, dtype=wp.float64, device=d),
            "normal": wp.zeros(n, dtype=wp.vec3d, device=d),
            "face": wp.full(n, -1, dtype=wp.int32, device=d),
        }
        return p

    def evaluate(self, x_ref: wp.array, disp: wp.array) -> None:
        self.a.refit(x_ref, disp)
        self.b.refit(x_ref, disp)
        for p in self.passes:
            o = p.out
            wp.launch(
                kc.node_to_surface,
                dim=len(p.slave.nodes),
                inputs=[p.master.mesh.id, p.master.tri_dev, p.master.nodes_dev, p.slaves, x_ref, disp, p.penalty,
                        p.multiplier, p.weight, float(self.search), 0.05, o["face"], o["conn"], o["fe"], o["ke"],
                        o["gap"], o["force"], o["normal"]],
                device=p.slave.device,
            )  # fmt: skip

    def penetration(self) -> float:
        """Largest penetration (mm) among nodes that carry force."""
        worst = 0.0
        for p in self.passes:
            g, f = p.out["gap"].numpy(), p.out["force"].numpy()
            if np.any(f > 0):
                worst = max(worst, float(-g[f > 0].min()))
        return worst

    def augment(self) -> None:
        for p in self.passes:
            lam = p.multiplier.numpy() - p.penalty.numpy() * p.out["gap"].numpy()
            lam = np.where(p.out["gap"].numpy() < 1e29, np.maximum(lam, 0.0), 0.0)
            p.multiplier.assign(lam)

    def report(self, regions: dict[str, dict[str, np.ndarray]] | None = None) -> dict:
        """Force on the first surface (N), contact area (mm^2), peak and mean pressure (MPa),
        for the pair, per surface and per region.

        regions: {surface name: {region name: boolean mask over that surface's nodes}}.
        """
        total = np.zeros(3)
        per_surface = {}
        for k, p in enumerate(self.passes):
            f = p.out["force"].numpy()
            nrm = p.out["normal"].numpy()
            # the force on a slave pushes it out of the master; on the first surface it is the
            # reaction of the second pass's slave force
            sign = 1.0 if k == 0 else -1.0
            total += sign * (f[:, None] * nrm).sum(axis=0)
            per_surface[p.slave.name] = (p.cell_pressure(), p.area, f / p.weight)
        out = _summary(*next(iter(per_surface.values()))[:2])
        out["force_N"] = total.tolist()
        out["force_magnitude_N"] = float(np.linalg.norm(total))
        if out["area_mm2"] > 0:  # with two passes the surfaces share the load unevenly: use the total
            out["mean_MPa"] = out["force_magnitude_N"] / out["area_mm2"]
        out["surfaces"] = {n: _summary(v[0], v[1]) for n, v in per_surface.items()}
        if regions:
            # per slave surface and region: its own pass's normal force (N), area and pressures
            out["regions"] = {}
            for sname, masks in regions.items():
                if sname in per_surface:
                    pr, ar, fs = per_surface[sname]
                    out["regions"][sname] = {}
                    for rname, mask in masks.items():
                        sel = np.asarray(mask, dtype=bool)
                        entry = _summary(pr[sel], ar[sel])
                        entry["force_N"] = float(fs[sel].sum())
                        out["regions"][sname][rname] = entry
        return out

    def nodal_pressure(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per slave surface: (global node ids, pressure in MPa)."""
        return {p.slave.name: (p.slave.nodes, p.nodal_pressure()) for p in self.passes}


def _summary(pressure: np.ndarray, area: np.ndarray) -> dict:
    on = pressure > 0
    a = float(area[on].sum())
    return {
        "area_mm2": a,
        "peak_MPa": float(pressure.max(initial=0.0)),
        "mean_MPa": float((pressure[on] * area[on]).sum() / a) if a > 0 else 0.0,
        "nodes_in_contact": int(on.sum()),
    }


class ContactSet:
    """All pairs as one dynamic family: its cells (slave + 3 master nodes) change every search."""

    dynamic = True

    def __init__(self, pairs: list[ContactPair]) -> None:
        self.pairs = pairs

    @property
    def passes(self) -> list[ContactPass]:
        return [p for pair in self.pairs for p in pair.passes]

    def candidate_conn(self, points: np.ndarray) -> np.ndarray:
        """(slave node, master node) pairs within reach, to seed the matrix pattern so that the
        cells found by later searches rarely need a new pattern."""
        from scipy.spatial import cKDTree

        pairs = []
        for pair in self.pairs:
            for p in pair.passes:
                tree = cKDTree(points[p.master.nodes])
                near = tree.query_ball_point(points[p.slave.nodes], r=pair.search + 2.0 * p.master.edge_length)
                for s, idx in zip(p.slave.nodes, near, strict=True):
                    pairs.extend((s, m) for m in p.master.nodes[np.asarray(idx, dtype=np.int64)])
        return np.array(pairs, dtype=np.int32).reshape(-1, 2)

    def penetration(self) -> float:
        return max((pair.penetration() for pair in self.pairs), default=0.0)

    def augment(self) -> None:
        for pair in self.pairs:
            pair.augment()

    def evaluate(self, x_ref: wp.array, disp: wp.array, want_tangent: bool = True) -> None:
        for pair in self.pairs:
            pair.evaluate(x_ref, disp)

    def local(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Active cells (m, 4), their local forces (m, 4, 3) and blocks (m, 16, 3, 3)."""
        conns, fes, kes = [], [], []
        for p in self.passes:
            f = p.out["force"].numpy()
            on = f > 0
            conns.append(p.out["conn"].numpy()[on])
            fes.append(p.out["fe"].numpy()[on])
            kes.append(p.out["ke"].numpy()[on])
        return np.concatenate(conns), np.concatenate(fes), np.concatenate(kes)
