"""``warpknee bench contact``: search throughput, the contact share of a Newton iteration, gap
violation and iterations with and without augmentation, for two blocks with non-matching meshes."""

from __future__ import annotations

import time

import numpy as np

from warpknee.bench.timing import best_of, machine, print_table, save
from warpknee.fe.builder import build_problem
from warpknee.fe.contact import ContactOptions
from warpknee.fe.device import init_warp, resolve_device
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import NewtonOptions, NewtonSolver
from warpknee.geometry.generators import box_mesh
from warpknee.geometry.mesh import HexMesh
from warpknee.model import NeoHookean


def _two_blocks(n: int):
    lo = box_mesh((10.0, 10.0, 4.0), (n, n, max(2, n // 3)))
    up = box_mesh((10.0, 10.0, 4.0), (n + 3, n + 3, max(2, n // 3)), origin=(0.0, 0.0, 4.0))
    mesh = HexMesh(np.vstack([lo.points, up.points]), np.vstack([lo.hexes, up.hexes + lo.n_nodes]))
    p = mesh.points
    a = mesh.surface_from_nodes(np.flatnonzero(np.isclose(p[: lo.n_nodes, 2], 4.0)))
    b = mesh.surface_from_nodes(lo.n_nodes + np.flatnonzero(np.isclose(up.points[:, 2], 4.0)))
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 2], 0.0), 2] = True
    fixed[np.isclose(p[:, 0], 0.0), 0] = True
    fixed[np.isclose(p[:, 1], 0.0), 1] = True
    top = np.isclose(p[:, 2], 8.0)
    fixed[top, 2] = True
    return mesh, a, b, fixed, top


# penalty factor 1: stiffer penalties make PCG + AMG slow; the augmentation closes the gap instead
PENALTY = 1.0


def _run(n: int, augment: bool, device: str) -> dict:
    mesh, a, b, fixed, top = _two_blocks(n)
    opts = ContactOptions(modulus=10.0, penalty_factor=PENALTY, max_augmentations=10 if augment else 0)
    layout = build_problem(
        mesh,
        [(NeoHookean(E=10.0, nu=0.45), mesh.element_sets["all"])],
        device,
        fixed_mesh=fixed,
        contact=[("blocks", ("lower", a), ("upper", b), opts)],
    )
    prob = layout.problem
    solver = NewtonSolver(prob, make_linear_solver("pcg", preconditioner="amg", rtol=1e-10), NewtonOptions(rtol=1e-8))
    target = prob.zero_loads()
    target.displacement[top, 2] = -0.4
    t0 = time.perf_counter()
    stats = solver.run_step("press", target, increments=2)
    wall = time.perf_counter() - t0
    pair = prob.contact.pairs[0]
    return {
        "elements": mesh.n_elements,
        "augmentation": augment,
        "newton_iterations": stats.newton_iterations,
        "augmentations": stats.augmentations,
        "linear_iterations": stats.linear_iterations,
        "max_penetration_mm": pair.penetration(),
        "contact_share": prob.timing["contact_s"] / prob.timing["evaluate_s"],
        "contact_share_of_newton": prob.timing["contact_s"] / wall,
        "evaluate_s": prob.timing["evaluate_s"],
        "seconds": wall,
        "layout": layout,
    }


def _divisions(elements: int) -> int:
    """n for two blocks of n x n x n/3 and (n + 3) x (n + 3) x n/3 hexahedra, about ``elements`` in all."""
    return max(6, round((1.5 * elements) ** (1.0 / 3.0)))


def run_contact_bench(
    device: str = "cpu",
    out: str | None = None,
    sizes: list[int] | None = None,
    augment: tuple[bool, ...] = (False, True),
) -> dict:
    """sizes: approximate element counts (default 4,590); augment: the runs to make, without
    (False) and with (True) augmented-Lagrangian updates."""
    init_warp()
    device = resolve_device(device)
    data = {"machine": machine(device), "runs": []}
    rows = []
    for n in [_divisions(size) for size in sizes] if sizes else [18]:  # 18: 4,590 hexahedra
        for aug in augment:
            r = _run(n, aug, device)
            layout = r.pop("layout")
            data["runs"].append(r)
            # a large size runs for a long time: each run is reported (and saved) as it finishes
            print(
                f"{r['elements']:,} hexahedra, augmentation {'on' if aug else 'off'}: "
                f"{r['newton_iterations']} Newton, {r['linear_iterations']} PCG iterations, "
                f"penetration {r['max_penetration_mm']:.2e} mm, contact {100 * r['contact_share']:.0f} % "
                f"of an evaluation and {100 * r['contact_share_of_newton']:.1f} % of the solve, "
                f"{r['seconds']:.1f} s",
                flush=True,
            )
            save(out, data)
            rows.append(
                [
                    f"{r['elements']:,}",
                    "yes" if aug else "no",
                    str(r["newton_iterations"]),
                    str(r["augmentations"]),
                    str(r["linear_iterations"]),
                    f"{r['max_penetration_mm']:.2e}",
                    f"{100 * r['contact_share']:.0f} %",
                    f"{100 * r['contact_share_of_newton']:.1f} %",
                    f"{r['seconds']:.1f}",
                ]
            )
    # search and integration throughput: one evaluation of all passes (refit, BVH search,
    # segment clipping and integration), at the last state of the largest problem
    cset = layout.problem.contact
    faces = sum(len(p.slave.quads) for p in cset.passes)
    t = best_of(lambda: cset.evaluate(layout.problem.x_ext, layout.problem.u), 5, device)
    segments = sum(getattr(p, "n_segments", len(p.slave.nodes)) for p in cset.passes)
    data["slave_faces_per_s"] = faces / t
    data["segments_per_s"] = segments / t
    print_table(
        f"Contact: two blocks, non-matching meshes, 10 % compression, PCG + AMG ({data['machine']})",
        [
            "elements",
            "augmented",
            "Newton it.",
            "augmentations",
            "linear it.",
            "max penetration (mm)",
            "contact share of evaluation",
            "contact share of Newton",
            "time (s)",
        ],
        rows,
        data=data,
    )
    print(
        f"\ncontact search + integration: {faces:,} slave faces, {segments:,} segments per evaluation: "
        f"{data['slave_faces_per_s']:,.0f} faces/s, {data['segments_per_s']:,.0f} segments/s"
    )
    save(out, data)
    return data
