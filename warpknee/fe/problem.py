"""A static problem in arrays: solid, constraints, loads, and its residual/tangent evaluation."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpknee.kernels import surface as ksurf

from .matrix import BlockMatrix
from .solid import GatherAssembler, HexSolid, rigid_body_modes
from .sparsity import build_pattern


@dataclass
class LoadState:
    """Values that are ramped within a step (at the step's end).

    displacement: (n, 3) mm, used on constrained dofs only; force: (n, 3) N nodal forces;
    pressure: (f,) MPa on the problem's pressure faces.
    """

    displacement: np.ndarray
    force: np.ndarray
    pressure: np.ndarray

    def copy(self) -> LoadState:
        return LoadState(self.displacement.copy(), self.force.copy(), self.pressure.copy())

    def blend(self, other: LoadState, t: float) -> LoadState:
        """(1 - t) self + t other."""
        return LoadState(
            (1 - t) * self.displacement + t * other.displacement,
            (1 - t) * self.force + t * other.force,
            (1 - t) * self.pressure + t * other.pressure,
        )


@dataclass
class Evaluation:
    """Residual R = f_int - f_ext (n, 3) N; the tangent is left in the problem's matrix."""

    residual: np.ndarray
    internal: np.ndarray
    external: np.ndarray
    inverted: tuple[int, float] | None = None
    pressure_area: np.ndarray = field(default_factory=lambda: np.zeros(0))


class StaticProblem:
    """Hexahedral solid with per-dof constraints, nodal forces and follower pressure faces."""

    def __init__(self, solid: HexSolid, fixed: np.ndarray, pressure_faces: np.ndarray | None = None) -> None:
        self.solid = solid
        self.device = solid.device
        mesh = solid.mesh
        self.n = mesh.n_nodes
        self.fixed = np.asarray(fixed, dtype=bool).reshape(self.n, 3)
        faces = np.zeros((0, 4), dtype=np.int32) if pressure_faces is None else np.asarray(pressure_faces, np.int32)
        self.faces = faces
        self.pattern = build_pattern(self.n, [mesh.hexes, faces])
        self.matrix = BlockMatrix(self.pattern, self.device)
        self.hex_gather = GatherAssembler(self.pattern, mesh.hexes, self.device)
        self.u = wp.zeros(self.n, dtype=wp.vec3d, device=self.device)
        self.f_int = wp.zeros(self.n, dtype=wp.vec3d, device=self.device)
        self.fixed_dev = wp.array(self.fixed.astype(np.float64), dtype=wp.vec3d, device=self.device)
        if len(faces):
            nf = len(faces)
            self.face_gather = GatherAssembler(self.pattern, faces, self.device)
            self.faces_dev = wp.array(faces, dtype=wp.int32, device=self.device)
            self.pressure_dev = wp.zeros(nf, dtype=wp.float64, device=self.device)
            self.ff = wp.zeros((nf, 4), dtype=wp.vec3d, device=self.device)
            self.kf = wp.zeros((nf, 16), dtype=wp.mat33d, device=self.device)
            self.kf_sym = wp.zeros((nf, 16), dtype=wp.mat33d, device=self.device)
            self.face_area = wp.zeros(nf, dtype=wp.float64, device=self.device)
            self.f_pres = wp.zeros(self.n, dtype=wp.vec3d, device=self.device)

    def zero_loads(self) -> LoadState:
        return LoadState(np.zeros((self.n, 3)), np.zeros((self.n, 3)), np.zeros(len(self.faces)))

    def near_null_space(self) -> np.ndarray:
        return rigid_body_modes(self.solid.mesh.points)

    def evaluate(self, u: np.ndarray, loads: LoadState, want_tangent: bool) -> Evaluation:
        """Residual (and, if asked, the unconstrained tangent in ``self.matrix``) at ``u``."""
        self.u.assign(u)
        self.solid.evaluate(self.u, want_tangent)
        worst = self.solid.worst_element()
        if worst[1] <= 0.0:
            return Evaluation(np.full((self.n, 3), np.nan), np.zeros((self.n, 3)), np.zeros((self.n, 3)), worst)
        self.hex_gather.vectors(self.solid.fe, self.f_int)
        if want_tangent:
            self.hex_gather.blocks(self.solid.ke, self.matrix)
        f_int = self.f_int.numpy()
        f_ext = np.array(loads.force, dtype=float)
        area = np.zeros(0)
        if len(self.faces):
            self.pressure_dev.assign(loads.pressure)
            wp.launch(
                ksurf.quad_pressure,
                dim=len(self.faces),
                inputs=[self.faces_dev, self.solid.x_ref, self.u, self.pressure_dev, int(want_tangent), self.ff,
                        self.kf, self.face_area],
                device=self.device,
            )  # fmt: skip
            self.face_gather.vectors(self.ff, self.f_pres)
            f_ext = f_ext + self.f_pres.numpy()
            area = self.face_area.numpy()
            if want_tangent:
                wp.launch(ksurf.negate_symmetric_part, dim=len(self.faces), inputs=[self.kf, self.kf_sym],
                          device=self.device)  # fmt: skip
                self.face_gather.blocks(self.kf_sym, self.matrix, add=True)
        return Evaluation(f_int - f_ext, f_int, f_ext, None, area)
