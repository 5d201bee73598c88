"""Hexahedral solids turned into device arrays: internal force, tangent, energy, stresses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from warpknee.fe.launch import launch_items, per_item
from warpknee.geometry.mesh import HexMesh
from warpknee.kernels import hex8
from warpknee.kernels.materials import MODEL_NEO_HOOKEAN, MODEL_OGDEN
from warpknee.model.materials import Material, NeoHookean, Ogden


class InvertedElementError(RuntimeError):
    """An element's Jacobian became non-positive."""

    def __init__(self, element: int, location: np.ndarray, jacobian: float, when: str) -> None:
        self.element = int(element)
        self.location = np.asarray(location, dtype=float)
        self.jacobian = float(jacobian)
        loc = ", ".join(f"{v:.3f}" for v in self.location)
        super().__init__(f"element {self.element} at ({loc}) mm is inverted {when} (det = {self.jacobian:.3e})")


def element_parameters(
    n_elements: int, assignments: list[tuple[Material, np.ndarray]]
) -> tuple[np.ndarray, np.ndarray]:
    """Per-element model ids and (mu, kvol, alpha) rows from (material, element ids) pairs."""
    model = np.full(n_elements, -1, dtype=np.int32)
    params = np.zeros((n_elements, 3))
    for mat, elems in assignments:
        elems = np.asarray(elems, dtype=np.int64)

        def per_element(values, elems=elems, name=mat.kind):
            arr = np.asarray(values, dtype=float)
            if arr.ndim and arr.shape != elems.shape:
                raise ValueError(f"{name}: {arr.size} per-element moduli given for {elems.size} elements")
            return np.broadcast_to(arr, elems.shape)

        if isinstance(mat, Ogden):
            model[elems] = MODEL_OGDEN
            kvol, alpha = mat.bulk, mat.alpha
        elif isinstance(mat, NeoHookean):
            model[elems] = MODEL_NEO_HOOKEAN
            kvol, alpha = mat.lame_lambda, 0.0
        else:
            raise TypeError(f"unsupported material {mat!r}")
        params[elems, 0] = per_element(mat.mu)
        params[elems, 1] = per_element(kvol)
        params[elems, 2] = alpha
    missing = np.flatnonzero(model < 0)
    if missing.size:
        raise ValueError(f"{missing.size} elements have no material (first: element {missing[0]})")
    return model, params


@dataclass
class ElementFields:
    """Element averages after a solve."""

    cauchy: np.ndarray  # (m, 3, 3) MPa
    log_strain: np.ndarray  # (m, 3, 3)
    jacobian: np.ndarray  # (m,)


class HexSolid:
    """Device-side view of a hexahedral mesh with its materials."""

    def __init__(
        self,
        mesh: HexMesh,
        model: np.ndarray,
        params: np.ndarray,
        device: str,
        mean_dilatation: bool | float = True,
    ) -> None:
        self.mesh = mesh
        self.device = device
        # share of the volumetric potential on the element's mean dilatation (kernels/hex8.py):
        # True 1 (locking-free), False 0 (full integration), or a blend in between
        share = float(mean_dilatation)
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"mean_dilatation must be a bool or a share in [0, 1], got {mean_dilatation!r}")
        self.mean_dilatation = share
        m = mesh.n_elements
        self.conn = wp.array(mesh.hexes, dtype=wp.int32, device=device)
        self.x_ref = wp.array(mesh.points, dtype=wp.vec3d, device=device)
        self.model = wp.array(np.asarray(model, dtype=np.int32), dtype=wp.int32, device=device)
        self.params = wp.array(np.asarray(params, dtype=np.float64), dtype=wp.float64, device=device)
        self.fe = wp.zeros((m, 8), dtype=wp.vec3d, device=device)
        self.ke = wp.zeros((m, 64), dtype=wp.mat33d, device=device)
        self.energy = wp.zeros(m, dtype=wp.float64, device=device)
        self.jmin = wp.zeros(m, dtype=wp.float64, device=device)
        self.check_reference()
        self.grad0, self.w0 = reference_gradients(self.conn, self.x_ref)

    def check_reference(self) -> np.ndarray:
        """Reference volumes (mm^3); raises on a non-positive reference Jacobian."""
        m = self.mesh.n_elements
        detj = wp.zeros(m, dtype=wp.float64, device=self.device)
        vol = wp.zeros(m, dtype=wp.float64, device=self.device)
        wp.launch(hex8.hex_reference_check, dim=m, inputs=[self.conn, self.x_ref, detj, vol], device=self.device)
        d = detj.numpy()
        bad = np.flatnonzero(d <= 0.0)
        if bad.size:
            e = bad[np.argmin(d[bad])]
            raise InvertedElementError(e, self.mesh.centroids()[e], d[e], "in the reference mesh")
        self.volumes = vol.numpy()
        return self.volumes

    def evaluate(self, disp: wp.array, want_tangent: bool) -> None:
        """Fill the local force/tangent buffers at displacement ``disp`` (vec3d, mm)."""
        each = per_item
        launch_items(
            hex8.hex_local,
            self.mesh.n_elements,
            [
                each(self.conn),
                each(self.grad0),
                each(self.w0),
                disp,
                each(self.model),
                each(self.params),
                self.mean_dilatation,
                int(want_tangent),
                each(self.fe),
                each(self.ke),
                each(self.energy),
                each(self.jmin),
            ],
            self.device,
        )

    def worst_element(self) -> tuple[int, float]:
        if self.mesh.n_elements == 0:
            return -1, float("inf")
        j = self.jmin.numpy()
        e = int(np.argmin(j))
        return e, float(j[e])

    def fields(self, disp: wp.array) -> ElementFields:
        m = self.mesh.n_elements
        sig = wp.zeros(m, dtype=wp.mat33d, device=self.device)
        eps = wp.zeros(m, dtype=wp.mat33d, device=self.device)
        jac = wp.zeros(m, dtype=wp.float64, device=self.device)
        wp.launch(
            hex8.hex_stress,
            dim=m,
            inputs=[self.conn, self.grad0, self.w0, disp, self.model, self.params, self.mean_dilatation, sig, eps, jac],
            device=self.device,
        )
        return ElementFields(sig.numpy(), eps.numpy(), jac.numpy())


def reference_gradients(conn: wp.array, x_ref: wp.array) -> tuple[wp.array, wp.array]:
    """Shape-function gradients dN/dX (1/mm) at the 2x2x2 Gauss points, (m, 64) with index
    8 q + a, and the points' reference volumes (mm^3), (m, 8), of the hexahedra ``conn``."""
    m = conn.shape[0]
    grad0 = wp.zeros((m, 64), dtype=wp.vec3d, device=conn.device)
    w0 = wp.zeros((m, 8), dtype=wp.float64, device=conn.device)
    if m:
        wp.launch(hex8.hex_reference_gradients, dim=m, inputs=[conn, x_ref, grad0, w0], device=conn.device)
    return grad0, w0


def rigid_body_modes(points: np.ndarray) -> np.ndarray:
    """(3n, 6) translations and infinitesimal rotations about the centroid: AMG near-null space."""
    x = points - points.mean(axis=0)
    n = len(points)
    b = np.zeros((n, 3, 6))
    for i in range(3):
        b[:, i, i] = 1.0
    b[:, 1, 3], b[:, 2, 3] = -x[:, 2], x[:, 1]
    b[:, 0, 4], b[:, 2, 4] = x[:, 2], -x[:, 0]
    b[:, 0, 5], b[:, 1, 5] = -x[:, 1], x[:, 0]
    return b.reshape(3 * n, 6)
