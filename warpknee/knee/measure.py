"""What is read off a solved knee: contact per compartment and pair, pressures, ligament and spine
forces, the tibia's and patella's poses, the stabilising springs' loads and the tibia's
rotational stiffness."""

from __future__ import annotations

import numpy as np

from warpknee.geometry.clearance import unpaired_clearance


def surface_resultant(pair, surface: str) -> np.ndarray:
    return pair.nodal_forces()[surface][1].sum(axis=0)


def _pair_summary(rep: dict) -> dict:
    return {
        "force_N": rep["force_magnitude_N"],
        "area_mm2": rep["area_mm2"],
        "peak_MPa": rep["peak_MPa"],
        "mean_MPa": rep["mean_MPa"],
    }


COMPARTMENTS = ("medial", "lateral")
TIBIAL_BODY_PARTS = tuple(f"tibial cartilage {side}" for side in COMPARTMENTS) + tuple(
    f"meniscus {side}" for side in COMPARTMENTS
)


def tibial_body_contact(layout) -> list[tuple[np.ndarray, np.ndarray]]:
    """The contact on the tibia with its cartilage and menisci as one free body: for every pair
    with one surface on that body and the other off it (the femur and patella on plateaus and
    menisci), that surface's nodes and the forces (N) on them. A pair within the body (meniscus
    on plateau) exerts no net force on it and is left out."""
    out = []
    for pair in layout.problem.contact.pairs:
        mine = [s.name for s in (pair.a, pair.b) if any(s.name.startswith(f"{part} ") for part in TIBIAL_BODY_PARTS)]
        if len(mine) == 1:
            out.append(pair.nodal_forces()[mine[0]])
    return out


def _surface_loads(pairs: list, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nodes of surface ``name``, the contact forces (N) the ``pairs`` it belongs to put on
    them, summed node by node, and the nodes' tributary areas (mm^2)."""
    force = None
    for pair in pairs:
        nodes, f = pair.nodal_forces()[name]
        force = f if force is None else force + f
    surface = pairs[0].a if pairs[0].a.name == name else pairs[0].b
    return nodes, force, surface.node_area


class KneeMeasures:
    """Read-outs of a solved knee, mixed into KneeRun (forces N, areas mm², pressures MPa, angles
    deg, translations mm)."""

    # -- reading the state ----------------------------------------------------------------
    def contact(self) -> dict:
        """Per pair, then per compartment: tibial load through the menisci (covered) and
        cartilage on cartilage (uncovered), contact areas and pressures on the tibial plateau."""
        pairs = {p.name: p for p in self.layout.problem.contact.pairs}
        out = {"pairs": {n: _pair_summary(p.report()) for n, p in pairs.items()}}
        for side in COMPARTMENTS:
            tf, mt = pairs[f"tf_{side}"], pairs[f"mt_{side}"]
            uncovered = surface_resultant(tf, f"tibial cartilage {side} articular")
            covered = surface_resultant(mt, f"tibial cartilage {side} articular")
            nodes, pressure, area = self.plateau_pressure(side)
            on = pressure > 0
            out[f"tf_{side}"] = {
                "force_N": float(np.linalg.norm(uncovered + covered)),
                "covered_N": float(np.linalg.norm(covered)),
                "uncovered_N": float(np.linalg.norm(uncovered)),
                "area_mm2": float(area[on].sum()),
                "peak_MPa": float(pressure.max(initial=0.0)),
                "mean_MPa": float((pressure[on] * area[on]).sum() / area[on].sum()) if on.any() else 0.0,
                "cop_mm": self._centre_of_pressure(nodes, pressure * area),
            }
        out["pf"] = self.patellar_contact()
        total = sum(out[f"tf_{s}"]["force_N"] for s in COMPARTMENTS)
        menisci = sum(out[f"tf_{s}"]["covered_N"] for s in COMPARTMENTS)
        out["menisci_share"] = menisci / total if total > 0 else 0.0
        return out

    def _centre_of_pressure(self, nodes: np.ndarray, load_N: np.ndarray) -> list[float] | None:
        """The plateau's centre of pressure (mm) in the tibia frame: the nodes' positions on the
        undeformed tibia (its frame is the femur's at the reference pose) weighted by the contact
        load on each; the cartilage's own compression (tenths of a mm) is left out. None without
        contact."""
        total = float(load_N.sum())
        if total <= 0.0:
            return None
        return ((load_N[:, None] * self.knee.mesh.points[nodes]).sum(axis=0) / total).tolist()

    def patellar_contact(self) -> dict:
        """The patella's contact over every pair its articular surface is in: the trochlea
        (``pf``) and, in a knee whose trochlea runs down onto the condyles, the condyles
        (``pc_medial``, ``pc_lateral``). Force (N, the resultant on the patella), area (mm^2),
        peak and mean (force over area) pressure."""
        name = "patellar cartilage articular"
        pairs = [p for p in self.layout.problem.contact.pairs if name in (p.a.name, p.b.name)]
        _, force, area = _surface_loads(pairs, name)
        pressure = np.linalg.norm(force, axis=1) / area
        on = pressure > 0
        total = float(np.linalg.norm(force.sum(axis=0)))
        bearing = float(area[on].sum())
        mean = total / bearing if bearing > 0 else 0.0
        return {
            "force_N": total,
            "covered_N": 0.0,
            "uncovered_N": total,
            "area_mm2": bearing,
            "peak_MPa": float(pressure.max(initial=0.0)),
            "mean_MPa": mean,
        }

    def plateau_pressure(self, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tibial plateau nodes, their contact pressure (MPa) from femur and meniscus together,
        and their tributary areas (mm^2)."""
        pairs = {p.name: p for p in self.layout.problem.contact.pairs}
        nodes, force, area = _surface_loads(
            [pairs[f"tf_{side}"], pairs[f"mt_{side}"]], f"tibial cartilage {side} articular"
        )
        return nodes, np.linalg.norm(force, axis=1) / area, area

    def ligaments(self) -> dict[str, float]:
        return {n: v["force_N"] for n, v in self.layout.problem.springs.report().items()}

    def tibial_spines(self) -> dict[str, dict]:
        """Per rigid stop (the tibial spines): the notch wall's push (N) and the gap (mm,
        negative where it presses), at the last evaluation; empty for a knee without them."""
        stops = self.layout.stops
        return stops.report() if stops is not None else {}

    def meniscal_attachments(self) -> dict[str, dict]:
        """Per meniscotibial ligament: the force (N) it holds its meniscus with and its largest
        stretch (mm), at the last evaluation; empty for a knee without them."""
        ties = self.layout.ties
        return ties.report() if ties is not None else {}

    def tibia(self) -> dict:
        lay, u = self.layout, self.solver.u
        ang = np.degrees(u[lay.rotation_node("tibia")])
        rot = {"flexion": float(ang[0]), "adduction": float(ang[1]), "internal": float(ang[2])}
        return {"translation_mm": u[lay.translation_node("tibia")].tolist(), "rotation_deg": rot}

    def patella(self) -> dict:
        """The patella's pose in the femur frame: the translation of its reference point (mm),
        its Cardan Z-X-Y angles (deg) as flexion (about the femur's -Z, positive as the knee
        flexes), spin (about the floating anterior axis) and tilt (about its own superior axis),
        and ``trochlear_angle_deg``, the polar angle of its reference point about the flexion
        axis (from anterior towards superior), which says where on the trochlea it rides."""
        lay, u = self.layout, self.solver.u
        b = lay.body_index("patella")
        ang = np.degrees(u[lay.rotation_node("patella")])
        t = u[lay.translation_node("patella")]
        x = lay.rigid.centres[b] + t
        return {
            "translation_mm": t.tolist(),
            "rotation_deg": {"flexion": float(-ang[0]), "spin": float(ang[1]), "tilt": float(ang[2])},
            "trochlear_angle_deg": float(np.degrees(np.arctan2(x[1], x[0]))),
        }

    def unpaired_clearance(self) -> dict:
        """How close the surfaces that no contact pair keeps apart come to the parts they must
        stay out of (``knee.unpaired()``) in the current configuration (mm, negative inside;
        geometry.clearance). A negative value means the result holds parts that pass through
        each other, which the model does not resist."""
        mesh = self.knee.mesh
        x = mesh.points + self.solver.u[: mesh.n_nodes]
        return unpaired_clearance(mesh, x, self.knee.unpaired(), self.options.device)

    def stabilization(self) -> dict:
        """Loads carried by the stabilising springs (N, N mm): should be small."""
        prob = self.layout.problem
        names = {prob.rigid.index[n]: n for n in prob.rigid.index}
        return {
            names[b]: {"force_N": f.tolist(), "moment_Nmm": m.tolist()}
            for b, (f, m) in prob.spring_loads(self.solver.u).items()
        }

    def rotation_stiffness(self) -> dict:
        """Stiffness of the tibia's free JCS rotations at the current equilibrium (N m/deg): the
        inverse of their compliance, each column the response of the linearised knee (tangent
        plus Newton-Krylov) to a unit JCS moment. Its smallest eigenvalue falling towards zero
        as the load grows is a limit point: the joint is losing that rotation's stability, and
        load control cannot follow it further. Empty when every rotation is held."""
        free = [i for i in range(3) if i not in self.held_rotations]
        if not free:
            return {}
        lay, solver = self.layout, self.solver
        r = lay.rotation_node("tibia")
        body = lay.rigid.bodies[lay.body_index("tibia")]
        jcs = body.rotation_axes
        dual = jcs.dual_basis(jcs.rotation(solver.u[r], degrees=False))
        compliance = np.zeros((len(free), len(free)))
        forces = []
        for k in free:
            f = np.zeros_like(solver.u)
            f[r] = 1e3 * dual[:, k]  # the moment vector (N mm) whose JCS component k is 1 N m
            forces.append(f)
        for col, (du, _) in enumerate(solver.linear_responses(solver.loads, forces)):
            compliance[:, col] = np.degrees(du[r, free])
        stiffness = np.linalg.inv(compliance)
        names = ("flexion", "adduction", "internal")
        return {
            "angles": [names[k] for k in free],
            "compliance_deg_per_Nm": compliance.tolist(),
            "stiffness_Nm_per_deg": {names[k]: float(stiffness[i, i]) for i, k in enumerate(free)},
            "smallest_Nm_per_deg": float(np.linalg.eigvalsh(0.5 * (stiffness + stiffness.T)).min()),
        }

    def tibia_balance(self, axial_N: float) -> dict:
        """Equilibrium of the tibia: the residual at its free dofs against the applied load."""
        lay = self.layout
        r = self.solver.last.residual
        t = lay.translation_node("tibia")
        free = ~lay.problem.fixed[t]
        return {
            "residual_N": float(np.linalg.norm(r[t][free])),
            "relative": float(np.linalg.norm(r[t][free]) / max(abs(axial_N), 1.0)),
        }
