"""One pass of a contact pair: contact points of a slave surface against a master surface.

Two formulations differ only in where the contact points lie (the kernel is shared):

- mortar (default): the slave faces' Gauss points (``order`` x ``order`` per face), each with
  its share of the face's area. The multiplier is interpolated from the slave nodes and its
  augmented-Lagrangian update drives each node's weighted gap
  g_a = sum_q N_a(q) w_q g_q / A_a to zero: one constraint per slave node, integrated over the
  surface, is what lets non-matching meshes carry a uniform pressure (the contact patch test),
  where node-to-surface contact lumps the load at nodes and does not.
- node-to-surface: one point per slave node with its tributary area (one query per node).

The penalty is eps = penalty_factor * modulus / h (MPa/mm), h the slave's mean edge length.
``smoothing`` (mm) rounds the pressure's kink at first touch over a band of that much gap: the
kernels' width is eps * smoothing (MPa).

With ``merge_boundary`` (mortar), the slave surface's boundary nodes carry no constraint of
their own: each one's multiplier is the mean of its interior neighbours' (the nodes it shares a
face with that are not on the boundary), and its weighted gap is shared among them in the same
proportions. This is the boundary modification of the multiplier space of mortar methods
(Wohlmuth 2000; Popp et al. 2012). An edge of the slave, such as a meniscus's thin inner rim,
then cannot pile up a multiplier of its own trying to close a gap the master wraps around.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import warp as wp

from warpknee.fe.contact_surface import ContactSurface
from warpknee.fe.launch import launch_items, per_item
from warpknee.kernels import contact as kc
from warpknee.kernels import mortar as km


def node_points(slave: ContactSurface):
    """One row per slave node (the node four times), N = (1, 0, 0, 0), weight its area."""
    n = len(slave.nodes)
    shape = np.zeros((n, 4))
    shape[:, 0] = 1.0
    local = np.repeat(np.arange(n, dtype=np.int32)[:, None], 4, axis=1)
    return slave.nodes[local].astype(np.int32), local, np.arange(n, dtype=np.int32), shape, slave.node_area.copy()


class ContactPass:
    """Slave contact points against the master's triangles, with multipliers on slave nodes."""

    width = 8  # cell nodes: 4 of the slave row, 4 of the master quad

    def __init__(
        self,
        slave: ContactSurface,
        master: ContactSurface,
        weight: float,
        penalty_factor: float,
        modulus: float,
        rows,
        smoothing: float = 0.0,
    ) -> None:
        """rows: (row nodes (m, 4) global, row nodes local to the slave, row of each point,
        shape values (n, 4), weights (n,) mm^2), from ``node_points``."""
        d = slave.device
        self.slave, self.master, self.weight = slave, master, weight
        self.eps = penalty_factor * modulus / slave.edge_length
        self.band = self.eps * smoothing  # MPa: width of the pressure ramp's rounded kink
        quads, local, face, shape, w = rows
        n_pts = len(face)
        self.n_points = n_pts
        # each slave node's row of (point, N_a w / A_a): its weighted average of point values
        node_of = local[face].ravel()
        nw = (shape * w[:, None]).ravel()
        keep = nw != 0.0
        node_of, nw = node_of[keep], nw[keep]
        pts = np.repeat(np.arange(n_pts, dtype=np.int32), 4)[keep]
        area = np.bincount(node_of, weights=nw, minlength=len(slave.nodes))
        order = np.argsort(node_of, kind="stable")
        offsets = np.zeros(len(slave.nodes) + 1, dtype=np.int32)
        np.cumsum(np.bincount(node_of, minlength=len(slave.nodes)), out=offsets[1:])
        self._offsets = wp.array(offsets, dtype=wp.int32, device=d)
        self._points = wp.array(pts[order], dtype=wp.int32, device=d)
        self._coef = wp.array(nw[order] / area[node_of[order]], dtype=wp.float64, device=d)
        self._rows = wp.array(quads, dtype=wp.int32, device=d)
        self._local = wp.array(local, dtype=wp.int32, device=d)
        self._face_of = wp.array(face, dtype=wp.int32, device=d)
        self._shape = wp.array(shape, dtype=kc.vec4d, device=d)
        self._weight = wp.array(w, dtype=wp.float64, device=d)
        self.multiplier = wp.zeros(len(slave.nodes), dtype=wp.float64, device=d)
        self.face = wp.full(n_pts, -1, dtype=wp.int32, device=d)
        self.conn = wp.zeros((n_pts, 8), dtype=wp.int32, device=d)
        self.fe = wp.zeros((n_pts, 8), dtype=wp.vec3d, device=d)
        self.ke = wp.zeros((n_pts, 64), dtype=wp.mat33d, device=d)
        self.gap = wp.zeros(n_pts, dtype=wp.float64, device=d)
        self.pressure = wp.zeros(n_pts, dtype=wp.float64, device=d)
        self._nodal = wp.zeros(len(slave.nodes), dtype=wp.float64, device=d)

    def evaluate(
        self, x_ref: wp.array, disp: wp.array, search: float, want_tangent: bool = True, search_again: bool = True
    ) -> None:
        # one kernel searches and gives forces and blocks together: the flags change nothing
        wp.launch(
            kc.surface_points,
            dim=self.n_points,
            inputs=[
                self.master.mesh.id,
                self.master.quads_dev,
                self._rows,
                self._local,
                self._face_of,
                self._shape,
                self._weight,
                x_ref,
                disp,
                self.multiplier,
                self.eps,
                self.band,
                self.weight,
                float(search),
                0.05,
                self.face,
                self.conn,
                self.fe,
                self.ke,
                self.gap,
                self.pressure,
            ],
            device=self.slave.device,
        )

    def nodal_average(self, values: wp.array) -> np.ndarray:
        """sum_q N_a w_q v_q / A_a at each slave node (the weighted gap for v = g)."""
        inputs = [self._offsets, self._points, self._coef, values, self._nodal]
        wp.launch(kc.weighted_sums, dim=len(self.slave.nodes), inputs=inputs, device=self.slave.device)
        return self._nodal.numpy().copy()

    def cells(self, want_tangent: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Cells that carry pressure: nodes (m, 8), local forces (m, 8, 3), blocks (m, 64, 3, 3)
        (None unless ``want_tangent``)."""
        on = self.pressure.numpy() > 0
        return self.conn.numpy()[on], self.fe.numpy()[on], self.ke.numpy()[on] if want_tangent else None

    def penetration(self) -> float:
        """Largest weighted penetration (mm) among slave nodes that carry pressure."""
        on = self.nodal_average(self.pressure) > 0
        return float(max(0.0, -self.nodal_average(self.gap)[on].min())) if np.any(on) else 0.0

    def augment(self) -> None:
        lam = self.multiplier.numpy() - self.eps * self.nodal_average(self.gap)
        self.multiplier.assign(np.maximum(lam, 0.0))


SLOTS = 16  # segments per slave triangle kept by the first search


# node move of the segments' forward differences: 1e-6 mm is 1e-7 of the knee's coordinates
# (round-off 1e-9 of a block, truncation about 1e-6), and far below any element or overlap size
FD_STEP_MM = 1e-6


def boundary_merge(local_quads: np.ndarray, n: int, merge: bool) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """(gather, scatter), both (n, n), for a surface of ``n`` nodes and quads ``local_quads``.
    gather @ node sums gives each constraint's sums: row a of an interior node is a plus
    1 / |I(b)| of every boundary node b whose interior neighbours I(b) include a; a merged
    boundary node's row is empty. scatter @ constraint multipliers gives every node's: its own
    on an interior node, the mean over I(b) on a merged boundary node. A boundary node without
    interior neighbours (a strip one face wide) keeps its own constraint. Without ``merge``
    both are the identity."""
    eye = sp.identity(n, format="csr")
    if not merge:
        return eye, eye
    q = np.asarray(local_quads)
    edges = np.sort(np.stack([q, np.roll(q, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = np.zeros(n, dtype=bool)
    boundary[uniq[counts == 1].ravel()] = True
    # node pairs sharing a face: (b, a) with b on the boundary and a interior
    pairs = np.stack(np.meshgrid(np.arange(4), np.arange(4), indexing="ij"), axis=-1).reshape(-1, 2)
    nb = q[:, pairs[:, 0]].ravel()
    na = q[:, pairs[:, 1]].ravel()
    keep = boundary[nb] & ~boundary[na]
    link = sp.csr_matrix((np.ones(int(keep.sum())), (nb[keep], na[keep])), shape=(n, n))  # sums duplicates
    link.data[:] = 1.0  # a pair shared by two faces counts once
    degree = np.asarray(link.sum(axis=1)).ravel()
    merged = boundary & (degree > 0)
    share = sp.diags(np.where(merged, 1.0 / np.maximum(degree, 1.0), 0.0)) @ link  # rows: merged b
    own = sp.diags((~merged).astype(float))
    scatter = (own + share).tocsr()
    gather = (own + share.T).tocsr()
    return gather, scatter


class MortarPass:
    """Segment-to-segment integration of the slave surface against the master (kernels.mortar),
    with multipliers on slave nodes driven by their weighted gaps."""

    width = 8

    def __init__(
        self,
        slave: ContactSurface,
        master: ContactSurface,
        weight: float,
        penalty_factor: float,
        modulus: float,
        min_cos: float = 0.2,
        smoothing: float = 0.0,
        merge_boundary: bool = False,
        overlap_tangent: bool = False,
    ) -> None:
        """min_cos: triangles face each other when their normals are within acos(min_cos) of opposite.
        overlap_tangent: the segments' blocks by forward differences of their forces
        (kernels.mortar.mortar_segment_jacobian), which include the overlaps' motion."""
        self.overlap_tangent = bool(overlap_tangent)
        d = slave.device
        # constraint rows (gather of node sums) and multiplier copies (scatter), slave-local
        self._gather, self._scatter = boundary_merge(slave.local_quads, len(slave.nodes), merge_boundary)
        self.slave, self.master, self.weight = slave, master, weight
        self.eps = penalty_factor * modulus / slave.edge_length
        self.band = self.eps * smoothing  # MPa: width of the pressure ramp's rounded kink
        self.min_cos = min_cos
        self._quads = wp.array(slave.quads, dtype=wp.int32, device=d)
        self._local = slave.local_quads
        self._local_dev = wp.array(slave.local_quads, dtype=wp.int32, device=d)
        n_tri = 4 * len(slave.quads)
        self._counts = wp.zeros(n_tri, dtype=wp.int32, device=d)
        self._slot_offsets = wp.array(SLOTS * np.arange(n_tri, dtype=np.int32), dtype=wp.int32, device=d)
        self._slot_limit = wp.full(n_tri, SLOTS, dtype=wp.int32, device=d)
        self._slots = wp.zeros((n_tri * SLOTS, 2), dtype=wp.int32, device=d)
        self.multiplier = wp.zeros(len(slave.nodes), dtype=wp.float64, device=d)
        self.n_segments = 0
        self._capacity = -1
        self._searched = False  # whether segments from a search are held
        self._has_tangent = True  # whether the last evaluation computed the blocks
        self._allocate(4 * len(slave.quads))

    def _allocate(self, m: int) -> None:
        d = self.slave.device
        self._capacity = m
        self.segments = wp.zeros((m, 2), dtype=wp.int32, device=d)
        self.conn = wp.zeros((m, 8), dtype=wp.int32, device=d)
        self.fe = wp.zeros((m, 8), dtype=wp.vec3d, device=d)
        self.ke = wp.zeros((m, 64), dtype=wp.mat33d, device=d)
        self.nodal = wp.zeros((m, 3), dtype=kc.vec4d, device=d)
        self.stiff = wp.zeros(m, dtype=wp.int32, device=d)

    def evaluate(
        self, x_ref: wp.array, disp: wp.array, search: float, want_tangent: bool = True, search_again: bool = True
    ) -> None:
        """Search and integrate the segments; their tangent blocks only if ``want_tangent`` (a
        line search or a finite-difference Jacobian product needs the forces alone). With
        ``search_again`` False the segments of the last search are integrated again."""
        d = self.slave.device
        m = self.master
        self._has_tangent = bool(want_tangent)
        if not search_again and self._searched:
            self._integrate(x_ref, disp, want_tangent)
            return
        self._searched = True
        n_tri = len(self._counts)
        args = [m.mesh.id, m.quads_dev, self._quads, x_ref, disp, float(search), self.min_cos, 1e-10]
        # one search with SLOTS places per slave triangle; a second, sized exactly, only if too few
        wp.launch(
            km.count_segments,
            dim=n_tri,
            inputs=[*args, self._slot_offsets, self._slot_limit, self._slots, self._counts],
            device=d,
        )
        counts = self._counts.numpy()
        if counts.max(initial=0) > SLOTS:
            offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
            slots = wp.zeros((int(counts.sum()), 2), dtype=wp.int32, device=d)
            wp.launch(
                km.count_segments,
                dim=n_tri,
                inputs=[*args, wp.array(offsets, dtype=wp.int32, device=d), self._counts, slots, self._counts],
                device=d,
            )
            found = slots.numpy()
        else:
            keep = np.arange(SLOTS)[None, :] < counts[:, None]
            found = self._slots.numpy().reshape(n_tri, SLOTS, 2)[keep]
        total = len(found)
        if total > self._capacity:
            self._allocate(int(1.5 * total))
        if total:
            wp.copy(self.segments, wp.array(found, dtype=wp.int32, device=d), count=2 * total)
        self.n_segments = total
        self._integrate(x_ref, disp, want_tangent)

    def _integrate(self, x_ref: wp.array, disp: wp.array, want_tangent: bool) -> None:
        total, d, m = self.n_segments, self.slave.device, self.master
        if total:
            shared = [m.quads_dev, self._quads, self._local_dev]
            launch_items(
                km.mortar_segments,
                total,
                [
                    *shared,
                    per_item(self.segments),
                    x_ref,
                    disp,
                    self.multiplier,
                    self.eps,
                    self.band,
                    self.weight,
                    per_item(self.conn),
                    per_item(self.fe),
                    per_item(self.ke),
                    per_item(self.nodal),
                    per_item(self.stiff),
                    # the overlaps' differences below write every block of a segment that
                    # carries pressure: the fixed-overlap blocks would only be overwritten
                    int(want_tangent and not self.overlap_tangent),
                ],
                d,
            )
            if want_tangent and self.overlap_tangent:
                launch_items(
                    km.mortar_segment_jacobian,
                    total,
                    [
                        *shared,
                        per_item(self.segments),
                        x_ref,
                        disp,
                        self.multiplier,
                        self.eps,
                        self.band,
                        self.weight,
                        FD_STEP_MM,
                        per_item(self.stiff),
                        per_item(self.ke),
                    ],
                    d,
                )

    def cells(self, want_tangent: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Pairs of a slave quad and a master quad that carry pressure, their segments summed:
        nodes (m, 8), local forces (m, 8, 3), blocks (m, 64, 3, 3) (None unless
        ``want_tangent``; the last evaluation must then have computed them)."""
        if want_tangent and not self._has_tangent:
            raise RuntimeError("contact blocks asked for after an evaluation without them")
        n = self.n_segments
        on = np.flatnonzero(self.stiff.numpy()[:n])
        seg = self.segments.numpy()[on]
        key = (seg[:, 0] // 4).astype(np.int64) * len(self.master.quads) + seg[:, 1] // 4
        uniq, inv = np.unique(key, return_inverse=True)
        order = on[np.argsort(inv, kind="stable")].astype(np.int32)
        offsets = np.zeros(len(uniq) + 1, dtype=np.int32)
        np.cumsum(np.bincount(inv, minlength=len(uniq)), out=offsets[1:])
        d = self.slave.device
        m = len(uniq)
        conn = wp.zeros((m, 8), dtype=wp.int32, device=d)
        fe = wp.zeros((m, 8), dtype=wp.vec3d, device=d)
        where = [wp.array(offsets, dtype=wp.int32, device=d), wp.array(order, dtype=wp.int32, device=d)]
        if not want_tangent:
            if m:
                wp.launch(km.merge_cell_forces, dim=(m, 8), inputs=[*where, self.conn, self.fe, conn, fe], device=d)
            return conn.numpy(), fe.numpy(), None
        ke = wp.zeros((m, 64), dtype=wp.mat33d, device=d)
        if m:
            inputs = [*where, self.conn, self.fe, self.ke, conn, fe, ke]
            wp.launch(km.merge_cells, dim=(m, 64), inputs=inputs, device=d)
        return conn.numpy(), fe.numpy(), ke.numpy()

    def nodal_sums(self) -> np.ndarray:
        """Per slave node: covered area (mm^2), int N g (mm^3) and int N p (N), (n, 3)."""
        n = self.n_segments
        out = np.zeros((len(self.slave.nodes), 3))
        if n:
            seg = self.segments.numpy()[:n, 0] // 4
            rows = self._local[seg]  # (n, 4)
            vals = self.nodal.numpy()[:n]  # (n, 3, 4)
            for c in range(3):
                out[:, c] = np.bincount(rows.ravel(), weights=vals[:, c, :].ravel(), minlength=len(out))
        return out

    def weighted_gap(self) -> np.ndarray:
        """Each slave node's gap (mm) averaged over its covered area; +inf where uncovered."""
        s = self.nodal_sums()
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(s[:, 0] > 0, s[:, 1] / s[:, 0], np.inf)

    def constraint_gap(self) -> tuple[np.ndarray, np.ndarray]:
        """The gaps the multipliers drive to zero: per constraint (a slave node, or with
        ``merge_boundary`` an interior node with its share of its boundary neighbours'), the gap
        (mm) averaged over its covered area (+inf where uncovered) and the force it carries (N)."""
        s = self._gather @ self.nodal_sums()
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(s[:, 0] > 0, s[:, 1] / s[:, 0], np.inf), s[:, 2]

    def penetration(self) -> float:
        """Largest weighted penetration (mm) among the constraints that carry pressure."""
        g, force = self.constraint_gap()
        on = force > 0
        return float(max(0.0, -g[on].min())) if np.any(on) else 0.0

    def augment(self) -> None:
        g, _ = self.constraint_gap()
        lam = np.where(np.isfinite(g), self.multiplier.numpy() - self.eps * np.where(np.isfinite(g), g, 0.0), 0.0)
        # a merged boundary node's row is empty (g = inf): its multiplier is copied from its
        # interior neighbours'
        self.multiplier.assign(self._scatter @ np.maximum(lam, 0.0))
