"""``warpknee bench fibrils``: fibril kernel throughput and a cartilage slab with and without
its network (METHOD 4.4 layout; 2.5 mm, E 10 -> 18 MPa, nu 0.49, 2 MPa pressure patch)."""

from __future__ import annotations

import time

import numpy as np

from warpknee.bench.timing import best_of, machine, print_table, save
from warpknee.fe.builder import build_problem
from warpknee.fe.device import init_warp, resolve_device
from warpknee.fe.fibrils import HexFibrilSet, MembraneSet
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import NewtonOptions, NewtonSolver
from warpknee.geometry.generators import box_mesh
from warpknee.geometry.networks import cartilage_network, slab_layers
from warpknee.model import Ogden
from warpknee.model.fibrils import HexFibrils, Membranes


def _throughput(n: int, device: str, repeat: int = 3) -> list[list[str]]:
    import warp as wp

    k = max(2, round(n ** (1 / 3)))
    mesh = box_mesh((float(k),) * 3, (k, k, k), distortion=0.1, seed=1)
    u = wp.array(0.02 * np.random.default_rng(0).standard_normal((mesh.n_nodes, 3)), dtype=wp.vec3d, device=device)
    x = wp.array(mesh.points, dtype=wp.vec3d, device=device)
    rows = []
    for kind in ("fixed", "principal"):
        fam = HexFibrilSet(
            [HexFibrils(kind, mesh.element_sets["all"], kind, 0.15, directions=(1.0, 0.0, 0.0))], mesh.hexes, device
        )
        fam.evaluate(x, u, True)
        t = best_of(lambda f=fam: f.evaluate(x, u, True), repeat, device)
        rows.append([f"hexahedron fibrils ({kind})", f"{mesh.n_elements:,}", f"{mesh.n_elements / t:,.0f}"])
    quads = mesh.surface_from_nodes(np.arange(mesh.n_nodes))
    for kind in ("fixed", "uniform"):
        mem = MembraneSet([Membranes(kind, quads, kind, 0.1, directions=(1.0, 0.0, 0.0))], device)
        mem.evaluate(x, u, True)
        t = best_of(lambda m=mem: m.evaluate(x, u, True), repeat, device)
        rows.append([f"membranes ({kind})", f"{len(quads):,}", f"{len(quads) / t:,.0f}"])
    return rows


def _slab(with_network: bool, device: str, divisions=(16, 16, 8)) -> dict:
    mesh = box_mesh((10.0, 10.0, 2.5), divisions)
    p = mesh.points
    e_mod = 18.0 + (10.0 - 18.0) * mesh.centroids()[:, 2] / 2.5
    mat = Ogden(E=e_mod, nu=0.49, alpha=2.0)
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 2], 0.0)] = True
    patch_nodes = np.flatnonzero(np.isclose(p[:, 2], 2.5) & (np.abs(p[:, 0] - 5) <= 2) & (np.abs(p[:, 1] - 5) <= 2))
    faces = mesh.surface_from_nodes(patch_nodes)
    fams, mems = cartilage_network(mesh, slab_layers(mesh, (0.0, 0.0, 1.0))) if with_network else ([], [])
    layout = build_problem(
        mesh,
        [(mat, mesh.element_sets["all"])],
        device,
        fixed_mesh=fixed,
        pressure_faces=faces,
        fibrils=fams,
        membranes=mems,
    )
    solver = NewtonSolver(
        layout.problem, make_linear_solver("pcg", preconditioner="amg", rtol=1e-10), NewtonOptions(rtol=1e-8)
    )
    target = layout.problem.zero_loads()
    target.pressure[:] = 2.0
    t0 = time.perf_counter()
    stats = solver.run_step("press", target, increments=4)
    wall = time.perf_counter() - t0
    force = float(solver.last.internal[np.isclose(p[:, 2], 0.0), 2].sum())
    depth = float(-solver.u[patch_nodes, 2].mean())
    return {
        "network": with_network,
        "elements": mesh.n_elements,
        "newton_iterations": stats.newton_iterations,
        "linear_iterations": stats.linear_iterations,
        "increments": len(stats.increments),
        "patch_displacement_mm": depth,
        "force_N": force,
        "stiffness_N_per_mm": force / depth,
        "seconds": wall,
    }


def run_fibril_bench(device: str = "cpu", out: str | None = None, size: int = 100_000) -> dict:
    init_warp()
    device = resolve_device(device)
    data = {"machine": machine(device)}
    rows = _throughput(size, device)
    data["throughput"] = rows
    print_table(
        f"Fibril kernels, force + tangent ({data['machine']})", ["kernel", "cells", "cells / s"], rows, data=data
    )
    slabs = [_slab(False, device), _slab(True, device)]
    data["slab"] = slabs
    print_table(
        "Cartilage slab 10 x 10 x 2.5 mm (16 x 16 x 8), 2 MPa patch on 4 x 4 mm, 4 increments, PCG + AMG",
        ["fibrils", "Newton it.", "linear it.", "patch displacement (mm)", "stiffness (N/mm)", "time (s)"],
        [
            [
                "network" if s["network"] else "matrix only",
                str(s["newton_iterations"]),
                str(s["linear_iterations"]),
                f"{s['patch_displacement_mm']:.4f}",
                f"{s['stiffness_N_per_mm']:.1f}",
                f"{s['seconds']:.1f}",
            ]
            for s in slabs
        ],
        data=data,
    )
    save(out, data)
    return data
