"""Rigid stops (model/stops.py) as a one-node local-tensor family on the device."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpknee.kernels import stops as kst
from warpknee.model.stops import PlaneStop


class StopSet:
    """All plane stops; ``nodes`` index the extended node array (the spheres' centres, body points)."""

    def __init__(self, stops: list[PlaneStop], nodes: np.ndarray, device: str) -> None:
        self.stops = list(stops)
        self.conn = np.asarray(nodes, dtype=np.int32).reshape(-1, 1)
        m = len(self.conn)
        self.device = device
        f64 = wp.float64

        def column(values) -> wp.array:
            return wp.array(np.asarray(values, dtype=float), dtype=f64, device=device)

        self.nodes_dev = wp.array(self.conn, dtype=wp.int32, device=device)
        self.normal = wp.array(
            np.array([s.normal for s in stops], dtype=float).reshape(m, 3), dtype=wp.vec3d, device=device
        )
        self.offset = column([s.offset_mm for s in stops])
        self.radius = column([s.radius_mm for s in stops])
        self.k = column([s.stiffness_N_per_mm for s in stops])
        self.d_t = column([s.transition_mm for s in stops])
        self.fe = wp.zeros((m, 1), dtype=wp.vec3d, device=device)
        self.ke = wp.zeros((m, 1), dtype=wp.mat33d, device=device)
        self.force = wp.zeros(m, dtype=f64, device=device)
        self.gap = wp.zeros(m, dtype=f64, device=device)

    def evaluate(self, x_ref: wp.array, disp: wp.array, want_tangent: bool = True) -> None:
        wp.launch(
            kst.plane_stop_local,
            dim=len(self.conn),
            inputs=[
                self.nodes_dev,
                x_ref,
                disp,
                self.normal,
                self.offset,
                self.radius,
                self.k,
                self.d_t,
                self.fe,
                self.ke,
                self.force,
                self.gap,
            ],
            device=self.device,
        )

    def forces(self) -> np.ndarray:
        """(m, 3) force (N) each plane exerts on its sphere, at the last evaluation."""
        return -self.fe.numpy()[:, 0]

    def report(self) -> dict[str, dict]:
        """Per stop: the plane's push (N) and the sphere's gap (mm; negative: pressed in)."""
        f, g = self.force.numpy(), self.gap.numpy()
        return {s.name: {"force_N": float(f[i]), "gap_mm": float(g[i])} for i, s in enumerate(self.stops)}
