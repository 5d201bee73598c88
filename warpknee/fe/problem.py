"""A static problem in arrays: solid, rigid bodies, springs, constraints, loads; its residual
and tangent."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpknee.fe.assembly import GatherAssembler
from warpknee.fe.matrix import BlockMatrix
from warpknee.fe.rigid import RigidCoupling
from warpknee.fe.solid import HexSolid, rigid_body_modes
from warpknee.fe.sparsity import expand_contributions, pattern_from_keys, pattern_keys, union_sorted
from warpknee.fe.springs import SpringSet
from warpknee.kernels import sparse as ks
from warpknee.kernels import surface as ksurf


@dataclass
class LoadState:
    """Values that are ramped within a step (at the step's end), one row per extended node.

    displacement: (N, 3) mm (radians on body rotation nodes), used on prescribed dofs only;
    force: (N, 3) N nodal forces (on a body's translation node: a force at its reference point;
    on its rotation node: a global moment vector in N mm); pressure: (f,) MPa per pressure face.
    """

    displacement: np.ndarray
    force: np.ndarray
    pressure: np.ndarray
    prestrain: float = 1.0  # share of the ligaments' reference strains applied (0 ... 1)

    def copy(self) -> LoadState:
        return LoadState(self.displacement.copy(), self.force.copy(), self.pressure.copy(), self.prestrain)

    def blend(self, other: LoadState, t: float) -> LoadState:
        """(1 - t) self + t other."""
        return LoadState(
            (1 - t) * self.displacement + t * other.displacement,
            (1 - t) * self.force + t * other.force,
            (1 - t) * self.pressure + t * other.pressure,
            (1 - t) * self.prestrain + t * other.prestrain,
        )

    def same_as(self, other: LoadState) -> bool:
        """Whether every ramped value equals ``other``'s: a step between the two has nothing to
        ramp, and each of its increments is the whole problem."""
        same = self.prestrain == other.prestrain and np.array_equal(self.displacement, other.displacement)
        return same and np.array_equal(self.force, other.force) and np.array_equal(self.pressure, other.pressure)


@dataclass
class Evaluation:
    """Reduced residual R = f_int - f_ext (N, 3); the tangent is left in the problem's matrix.

    On body rows: translation rows in N, rotation rows are JCS moments (N mm) conjugate to the
    body's angles.
    """

    residual: np.ndarray
    internal: np.ndarray
    external: np.ndarray
    inverted: tuple[int, float] | None = None
    pressure_area: np.ndarray = field(default_factory=lambda: np.zeros(0))


class StaticProblem:
    """Hexahedral solid, optional rigid bodies and springs, per-dof constraints and loads."""

    def __init__(
        self,
        solid: HexSolid,
        fixed: np.ndarray,
        pressure_faces: np.ndarray | None = None,
        rigid: RigidCoupling | None = None,
        springs: SpringSet | None = None,
        symmetric_tangent: bool = True,
        extra_families: list | None = None,
        body_springs: dict[int, tuple[float, float]] | None = None,
    ) -> None:
        """``symmetric_tangent=False`` keeps the non-symmetric parts of follower pressure and fixed
        body moments in the tangent (quadratic convergence, direct solver only). ``extra_families`` are
        further local-tensor families (fibrils, membranes): objects with ``conn`` (m, k), ``fe``,
        ``ke`` and ``evaluate(x_ref, u, want_tangent)``."""
        self.symmetric_tangent = bool(symmetric_tangent)
        self.timing = {"evaluate_s": 0.0, "contact_s": 0.0, "evaluations": 0}
        self._searched_u: np.ndarray | None = None  # the displacement of the last contact search
        self.solid = solid
        self.rigid = rigid
        self.springs = springs
        self.device = solid.device
        mesh = solid.mesh
        self.n = rigid.n_total if rigid else mesh.n_nodes
        x_ext = rigid.x_ref if rigid else mesh.points
        self.x_ext = wp.array(x_ext, dtype=wp.vec3d, device=self.device)
        self._x_ext_host = x_ext
        fixed = np.asarray(fixed, dtype=bool).reshape(self.n, 3)
        dependent = rigid.dependent() if rigid else np.zeros_like(fixed)
        self.prescribed = fixed & ~dependent
        self.fixed = fixed | dependent
        faces = np.zeros((0, 4), dtype=np.int32) if pressure_faces is None else np.asarray(pressure_faces, np.int32)
        self.faces = faces
        self.families = ([springs] if springs is not None else []) + list(extra_families or [])
        self.contact = next((f for f in self.families if getattr(f, "dynamic", False)), None)
        self.families = [f for f in self.families if f is not self.contact]
        self._slave_args = (rigid.slave_of, rigid.t_base, rigid.r_base) if rigid else (None, 0, 0)
        seed = np.zeros(0, dtype=np.int64)
        if self.contact is not None:
            cand = self.contact.candidate_conn(x_ext)
            if len(cand):
                c = expand_contributions(cand, *self._slave_args)
                seed = np.unique(c.rows * self.n + c.cols)
        # weak grounded springs on body dofs (index -> (N/mm, N mm/rad)): they keep a body whose
        # contacts are still open from floating; their forces are reported, and should be small
        self.body_springs = dict(body_springs or {})
        self._build_assembly(seed)
        self.u = wp.zeros(self.n, dtype=wp.vec3d, device=self.device)
        self.f_int = wp.zeros(self.n, dtype=wp.vec3d, device=self.device)
        self.f_tmp = wp.zeros(self.n, dtype=wp.vec3d, device=self.device)
        self.fixed_dev = wp.array(self.fixed.astype(np.float64), dtype=wp.vec3d, device=self.device)
        self.left_ops = wp.zeros(self.n, dtype=wp.mat33d, device=self.device)
        self.right_ops = wp.zeros(self.n, dtype=wp.mat33d, device=self.device)
        if len(faces):
            nf = len(faces)
            self.faces_dev = wp.array(faces, dtype=wp.int32, device=self.device)
            self.pressure_dev = wp.zeros(nf, dtype=wp.float64, device=self.device)
            self.ff = wp.zeros((nf, 4), dtype=wp.vec3d, device=self.device)
            self.kf = wp.zeros((nf, 16), dtype=wp.mat33d, device=self.device)
            self.kf_sym = wp.zeros((nf, 16), dtype=wp.mat33d, device=self.device)
            self.face_area = wp.zeros(nf, dtype=wp.float64, device=self.device)

    def _build_assembly(self, extra_keys: np.ndarray) -> None:
        """Pattern, matrix and gather maps for all fixed families plus the contact blocks
        ``extra_keys`` (sorted unique block keys, row * n + col). The first call builds the
        fixed families' gather maps; a later one (contact grew the pattern) moves them onto the
        larger pattern, which costs a search over the blocks instead of a sort of every
        contribution."""
        first = not hasattr(self, "_fixed_keys")
        if first:
            mesh = self.solid.mesh
            families = [(mesh.hexes, expand_contributions(mesh.hexes, *self._slave_args))]
            if len(self.faces):
                families.append((self.faces, expand_contributions(self.faces, *self._slave_args)))
            for fam in self.families:
                families.append((fam.conn, expand_contributions(fam.conn, *self._slave_args)))
            self._fixed_keys = pattern_keys(self.n, [c for _, c in families])
        self._extra_keys = extra_keys
        self.pattern = pattern_from_keys(self.n, union_sorted(self._fixed_keys, extra_keys))
        self.matrix = BlockMatrix(self.pattern, self.device)
        if first:
            gathers = [GatherAssembler(self.pattern, conn, c, self.device) for conn, c in families]
            self.hex_gather = gathers.pop(0)
            self.face_gather = gathers.pop(0) if len(self.faces) else None
            self.family_gathers = gathers
        else:
            for gather in [self.hex_gather, self.face_gather, *self.family_gathers]:
                if gather is not None:
                    gather.move_to(self.pattern)
        self.pattern_builds = getattr(self, "pattern_builds", 0) + 1
        rigid = self.rigid
        if rigid is not None and rigid.bodies:
            keys = self.pattern.keys()
            rn = np.array([rigid.r_node(b) for b in range(len(rigid.bodies))], dtype=np.int64)
            self._body_diag = wp.array(
                np.searchsorted(keys, rn * self.n + rn).astype(np.int32), dtype=wp.int32, device=self.device
            )
            self._body_blocks = wp.zeros(len(rn), dtype=wp.mat33d, device=self.device)
            if self.body_springs:
                idx = list(self.body_springs)
                nodes = np.array([rigid.t_node(b) for b in idx] + [rigid.r_node(b) for b in idx], dtype=np.int64)
                k = [self.body_springs[b][0] for b in idx] + [self.body_springs[b][1] for b in idx]
                self._spring_nodes = nodes
                # the assembly is rebuilt when contact needs a larger pattern: keep the springs' state
                if not hasattr(self, "_spring_k"):
                    self._spring_k = np.array(k, dtype=float)
                    # where each spring is unstretched (mm, rad): the reference state unless re-anchored
                    self._spring_anchor = np.zeros((len(nodes), 3))
                self._spring_diag = wp.array(
                    np.searchsorted(keys, nodes * self.n + nodes).astype(np.int32), dtype=wp.int32, device=self.device
                )
                eye = np.eye(3)[None] * self._spring_k[:, None, None]
                self._spring_blocks = wp.array(eye, dtype=wp.mat33d, device=self.device)

    def _contact_gather(self, conn: np.ndarray):
        """Where the contact's local blocks go in the pattern, growing the pattern first if
        some block is not in it yet (a contact cell that was not a candidate before): its
        contributions, their destination blocks and the order that sorts them."""
        contrib = expand_contributions(conn, *self._slave_args)
        keys = self.pattern.keys()
        want = contrib.rows * self.n + contrib.cols
        dest = np.searchsorted(keys, want)
        missing = keys[np.minimum(dest, len(keys) - 1)] != want
        if np.any(missing):
            self._build_assembly(union_sorted(self._extra_keys, np.unique(want[missing])))
            keys = self.pattern.keys()
            dest = np.searchsorted(keys, want)
        return contrib, dest, np.argsort(dest, kind="stable")

    def _add_contact_blocks(self, gather, ke: np.ndarray) -> None:
        """Add the contact's local blocks ``ke`` to the matrix (``gather`` from _contact_gather)."""
        contrib, dest, order = gather
        # the blocks the contact touches, each once, and their contributions' offsets in
        # ``order`` (which sorts ``dest`` already: the runs of equal destinations)
        ordered = dest[order]
        starts = np.flatnonzero(np.diff(ordered, prepend=-1))
        blocks = ordered[starts]
        offsets = np.append(starts, len(ordered)).astype(np.int32)
        d = self.device
        inputs = [
            wp.array(blocks.astype(np.int32), dtype=wp.int32, device=d),
            wp.array(ke.reshape(-1, 3, 3), dtype=wp.mat33d, device=d),
            wp.array(offsets, dtype=wp.int32, device=d),
            wp.array(contrib.slots[order].astype(np.int32), dtype=wp.int32, device=d),
            wp.array(contrib.left[order].astype(np.int32), dtype=wp.int32, device=d),
            wp.array(contrib.right[order].astype(np.int32), dtype=wp.int32, device=d),
            self.left_ops,
            self.right_ops,
            self.matrix.values,
        ]
        wp.launch(ks.gather_blocks_at, dim=len(blocks), inputs=inputs, device=d)

    def augment(self, round_: int) -> bool:
        """Augmented-Lagrangian update of the contact multipliers while the largest penetration
        exceeds the pairs' gap tolerance (mm), at most ``max_augmentations`` rounds; True when
        updated (the increment must be solved again)."""
        if self.contact is None:
            return False
        if round_ >= max(pair.options.max_augmentations for pair in self.contact.pairs) or not self.penetrating():
            return False
        self.contact.augment()
        return True

    def penetrating(self) -> bool:
        """Whether the largest penetration at the last evaluation exceeds the pairs' gap
        tolerance (mm): an augmented-Lagrangian round would update the multipliers."""
        if self.contact is None:
            return False
        return self.contact.penetration() > min(pair.options.gap_tolerance for pair in self.contact.pairs)

    def zero_loads(self) -> LoadState:
        return LoadState(np.zeros((self.n, 3)), np.zeros((self.n, 3)), np.zeros(len(self.faces)))

    def near_null_space(self) -> np.ndarray:
        b = rigid_body_modes(self._x_ext_host).reshape(self.n, 3, 6)
        if self.rigid is not None and self.rigid.bodies:
            r = self.rigid
            rows = r.r_base + np.arange(len(r.bodies))
            b[rows] = 0.0
            for i, body in enumerate(r.bodies):
                b[rows[i], :, 3:] = np.diag(body.rotation_axes.signs)  # angles of a rigid rotation
        return b.reshape(3 * self.n, 6)

    def kinematics(self, u: np.ndarray):
        """Move slave rows of ``u`` (in place) with their bodies; returns (axes, r) or None."""
        return self.rigid.kinematics(u) if self.rigid is not None else None

    def evaluate(
        self, u: np.ndarray, loads: LoadState, want_tangent: bool, searched_at: np.ndarray | None = None
    ) -> Evaluation:
        """Residual (and, if asked, the tangent in ``self.matrix``) at ``u``.

        Slave rows of ``u`` are overwritten from their bodies' rows. ``searched_at``: a state
        ``u`` is a tiny perturbation of (a finite-difference product); if the last contact
        search was made there, its segments are integrated again without a new search, which
        is half the cost of a residual on the knee and keeps the difference free of segments
        that appear or vanish.
        """
        t_start = time.perf_counter()
        try:
            return self._evaluate(u, loads, want_tangent, searched_at)
        finally:
            self.timing["evaluate_s"] += time.perf_counter() - t_start
            self.timing["evaluations"] += 1

    def _evaluate(
        self, u: np.ndarray, loads: LoadState, want_tangent: bool, searched_at: np.ndarray | None = None
    ) -> Evaluation:
        kin = self.kinematics(u)
        self.u.assign(u)
        self.solid.evaluate(self.u, want_tangent)
        worst = self.solid.worst_element()
        if worst[1] <= 0.0:
            nan = np.full((self.n, 3), np.nan)
            return Evaluation(nan, nan, nan, worst)
        contact_gather, c_conn = None, None
        if self.contact is not None:
            t_contact = time.perf_counter()
            last = self._searched_u
            search = searched_at is None or last is None or not np.array_equal(searched_at, last)
            self.contact.evaluate(self.x_ext, self.u, want_tangent, search)
            if search:
                self._searched_u = u.copy()
            c_conn, c_fe, c_ke = self.contact.local(want_tangent)
            if want_tangent and len(c_conn):
                # before anything is assembled: a contact cell new to the pattern grows it
                contact_gather = self._contact_gather(c_conn)
            self.timing["contact_s"] += time.perf_counter() - t_contact
        if want_tangent and kin is not None:
            left, right = self.rigid.operators(*kin)
            self.left_ops.assign(left)
            self.right_ops.assign(right)
        self.hex_gather.vectors(self.solid.fe, self.f_int)
        f_int = self.f_int.numpy().copy()
        if want_tangent:
            self.hex_gather.blocks(self.solid.ke, self.matrix, self.left_ops, self.right_ops, add=False)
        if self.springs is not None:
            self.springs.set_prestrain(loads.prestrain)
        for fam, gather in zip(self.families, self.family_gathers, strict=True):
            fam.evaluate(self.x_ext, self.u, want_tangent)
            gather.vectors(fam.fe, self.f_tmp)
            f_int += self.f_tmp.numpy()
            if want_tangent:
                gather.blocks(fam.ke, self.matrix, self.left_ops, self.right_ops, add=True)
        if c_conn is not None:
            np.add.at(f_int, c_conn.ravel(), c_fe.reshape(-1, 3))
            if contact_gather is not None:
                self._add_contact_blocks(contact_gather, c_ke)
        f_ext = np.array(loads.force, dtype=float)
        moments = np.zeros((0, 3))
        if self.rigid is not None and self.rigid.bodies:
            rows = slice(self.rigid.r_base, self.rigid.n_total)
            moments = f_ext[rows].copy()
            f_ext[rows] = 0.0
        area = np.zeros(0)
        if len(self.faces):
            self.pressure_dev.assign(loads.pressure)
            wp.launch(
                ksurf.quad_pressure,
                dim=len(self.faces),
                inputs=[
                    self.faces_dev,
                    self.solid.x_ref,
                    self.u,
                    self.pressure_dev,
                    int(want_tangent),
                    self.ff,
                    self.kf,
                    self.face_area,
                ],
                device=self.device,
            )
            self.face_gather.vectors(self.ff, self.f_tmp)
            f_ext += self.f_tmp.numpy()
            area = self.face_area.numpy()
            if want_tangent:
                wp.launch(
                    ksurf.load_stiffness_blocks,
                    dim=len(self.faces),
                    inputs=[self.kf, int(self.symmetric_tangent), self.kf_sym],
                    device=self.device,
                )
                self.face_gather.blocks(self.kf_sym, self.matrix, self.left_ops, self.right_ops, add=True)
        if kin is None:
            return Evaluation(f_int - f_ext, f_int, f_ext, None, area)
        axes, r = kin
        full_residual = f_int - f_ext
        internal = self.rigid.reduce(f_int, axes, r)
        external = self.rigid.reduce(f_ext, axes, r)
        gen = np.einsum("bji,bj->bi", axes, moments)  # A^T M: generalised external moments
        external[self.rigid.r_base :] += gen
        if want_tangent and self.rigid.bodies:
            g = self.rigid.geometric_blocks(full_residual, axes, r, moments, self.symmetric_tangent)
            self._body_blocks.assign(g)
            wp.launch(
                ks.add_blocks,
                dim=len(g),
                inputs=[self._body_diag, self._body_blocks, self.matrix.values],
                device=self.device,
            )
        if self.body_springs:
            internal[self._spring_nodes] += self._spring_k[:, None] * (u[self._spring_nodes] - self._spring_anchor)
            if want_tangent:
                inputs = [self._spring_diag, self._spring_blocks, self.matrix.values]
                wp.launch(ks.add_blocks, dim=len(self._spring_nodes), inputs=inputs, device=self.device)
        return Evaluation(internal - external, internal, external, None, area)

    def spring_loads(self, u: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Per body index with a stabilising spring: its force (N) and generalised moment (N mm)."""
        out = {}
        n = len(self.body_springs)
        if n:
            load = self._spring_k[:, None] * (u[self._spring_nodes] - self._spring_anchor)  # as evaluate applies it
            for i, b in enumerate(self.body_springs):
                out[b] = (load[i], load[n + i])
        return out

    def spring_energy(self, u: np.ndarray) -> float:
        """Elastic energy (N mm) stored in the stabilising springs at ``u``: what re-anchoring
        them there takes out of the system."""
        if not self.body_springs:
            return 0.0
        stretch = u[self._spring_nodes] - self._spring_anchor
        return float(0.5 * np.sum(self._spring_k[:, None] * stretch**2))

    def scale_springs(self, factor: float) -> None:
        """Multiply the stabilising springs' stiffness by ``factor`` (anchors unchanged)."""
        if self.body_springs:
            self._spring_k = self._spring_k * factor
            eye = np.eye(3)[None] * self._spring_k[:, None, None]
            self._spring_blocks.assign(eye)

    def spring_stiffness(self) -> np.ndarray:
        """Current stiffness of each spring (translations N/mm, then rotations N mm/rad)."""
        return self._spring_k.copy() if self.body_springs else np.zeros(0)

    def set_springs(self, stiffness: np.ndarray, u: np.ndarray) -> None:
        """Give the springs ``stiffness`` while the loads they carry at ``u`` stay as they are
        (the anchors move to make it so)."""
        if self.body_springs:
            load = self._spring_k[:, None] * (u[self._spring_nodes] - self._spring_anchor)
            self._spring_k = np.asarray(stiffness, dtype=float).copy()
            # a spring without stiffness (on a held angle) carries nothing: anchor it at u
            k = np.where(self._spring_k > 0, self._spring_k, np.inf)[:, None]
            self._spring_anchor = u[self._spring_nodes] - load / k
            self._spring_blocks.assign(np.eye(3)[None] * self._spring_k[:, None, None])

    def spring_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The springs' stiffness and anchors, to put back with ``restore_springs``."""
        if not self.body_springs:
            return np.zeros(0), np.zeros((0, 3))
        return self._spring_k.copy(), self._spring_anchor.copy()

    def restore_springs(self, state: tuple[np.ndarray, np.ndarray]) -> None:
        if self.body_springs:
            self._spring_k, self._spring_anchor = state[0].copy(), state[1].copy()
            self._spring_blocks.assign(np.eye(3)[None] * self._spring_k[:, None, None])

    def anchor_springs(self, u: np.ndarray) -> None:
        """Make the stabilising springs unstretched at ``u``: they keep their stiffness, which
        holds bodies whose contacts are open, but stop pulling bodies back towards the
        reference pose after large physiological motions (a patella that has slid 30 mm down
        its trochlea in flexion)."""
        if self.body_springs:
            self._spring_anchor = u[self._spring_nodes].copy()
