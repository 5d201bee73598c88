"""Fibril families and membranes as local-tensor families on the device."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpknee.fe.launch import launch_items, per_item
from warpknee.fe.solid import reference_gradients
from warpknee.kernels import fibrils as kf
from warpknee.model.fibrils import HexFibrils, Membranes


class _Family:
    """A family of cells (conn (m, k)) with local force (m, k) and tangent (m, k*k) buffers."""

    def __init__(self, conn: np.ndarray, device: str) -> None:
        self.conn = np.ascontiguousarray(conn, dtype=np.int32)
        m, k = self.conn.shape
        self.device = device
        self.conn_dev = wp.array(self.conn, dtype=wp.int32, device=device)
        self.fe = wp.zeros((m, k), dtype=wp.vec3d, device=device)
        self.ke = wp.zeros((m, k * k), dtype=wp.mat33d, device=device)
        self.strain = wp.zeros(m, dtype=wp.float64, device=device)


class HexFibrilSet(_Family):
    """All hexahedral fibril families, one row per (family, element)."""

    def __init__(self, families: list[HexFibrils], hexes: np.ndarray, device: str) -> None:
        self.families = families
        elems = np.concatenate([f.elements for f in families])
        super().__init__(hexes[elems], device)
        self.owner = np.concatenate([np.full(len(f.elements), i) for i, f in enumerate(families)])
        kind = np.concatenate([np.full(len(f.elements), 0 if f.kind == "fixed" else 1) for f in families])
        cat = np.concatenate
        self.kind = wp.array(kind.astype(np.int32), dtype=wp.int32, device=device)
        self.direction = wp.array(cat([f.directions for f in families]), dtype=wp.vec3d, device=device)
        self.phi = wp.array(
            cat([np.full(len(f.elements), f.volume_fraction) for f in families]), dtype=wp.float64, device=device
        )
        self.modulus = wp.array(
            cat([np.full(len(f.elements), f.law.modulus) for f in families]), dtype=wp.float64, device=device
        )
        self.e_t = wp.array(
            cat([np.full(len(f.elements), f.law.transition_strain) for f in families]), dtype=wp.float64, device=device
        )
        self._reference = None  # (x_ref pointer, gradients, point volumes)

    def evaluate(self, x_ref: wp.array, disp: wp.array, want_tangent: bool) -> None:
        if self._reference is None or self._reference[0] != x_ref.ptr:
            # the reference mesh's gradients, once (x_ref is the problem's fixed reference)
            self._reference = (x_ref.ptr, *reference_gradients(self.conn_dev, x_ref))
        _, grad0, w0 = self._reference
        rows = [self.conn_dev, grad0, w0]
        launch_items(
            kf.hex_fibrils,
            len(self.conn),
            [
                *map(per_item, rows),
                disp,
                *map(per_item, [self.kind, self.direction, self.phi, self.modulus, self.e_t]),
                int(want_tangent),
                *map(per_item, [self.fe, self.ke, self.strain]),
            ],
            self.device,
        )

    def report(self) -> dict[str, dict]:
        e = self.strain.numpy()
        return {
            f.name: {"max_fibril_strain_pct": float(100 * e[self.owner == i].max()), "elements": len(f.elements)}
            for i, f in enumerate(self.families)
        }


class MembraneSet(_Family):
    """All fibril membranes, one row per quad."""

    def __init__(self, layers: list[Membranes], device: str) -> None:
        self.layers = layers
        cat = np.concatenate
        super().__init__(cat([m.quads for m in layers]), device)
        self.owner = cat([np.full(len(m.quads), i) for i, m in enumerate(layers)])
        kind = cat([np.full(len(m.quads), 0 if m.kind == "fixed" else 1) for m in layers]).astype(np.int32)
        self.kind = wp.array(kind, dtype=wp.int32, device=device)
        self.direction = wp.array(cat([m.directions for m in layers]), dtype=wp.vec3d, device=device)
        self.thickness = wp.array(cat([m.thickness for m in layers]), dtype=wp.float64, device=device)
        self.modulus = wp.array(
            cat([np.full(len(m.quads), m.law.modulus) for m in layers]), dtype=wp.float64, device=device
        )
        self.e_t = wp.array(
            cat([np.full(len(m.quads), m.law.transition_strain) for m in layers]), dtype=wp.float64, device=device
        )

    def evaluate(self, x_ref: wp.array, disp: wp.array, want_tangent: bool) -> None:
        launch_items(
            kf.quad_membranes,
            len(self.conn),
            [
                per_item(self.conn_dev),
                x_ref,
                disp,
                *map(per_item, [self.kind, self.direction, self.thickness, self.modulus, self.e_t]),
                int(want_tangent),
                *map(per_item, [self.fe, self.ke, self.strain]),
            ],
            self.device,
        )

    def report(self) -> dict[str, dict]:
        e = self.strain.numpy()
        return {
            m.name: {"max_fibril_strain_pct": float(100 * e[self.owner == i].max()), "quads": len(m.quads)}
            for i, m in enumerate(self.layers)
        }
