"""``warpknee bench solver``: one linear solve of a nearly incompressible tangent, per solver.

The problem: a block of Ogden material (E = 12 MPa, nu = 0.49) clamped at its base and loaded
by a uniform downward force on its top, tangent at the reference state. Each solver solves to
a relative residual of 1e-8; set-up (factorisation, AMG hierarchy) is timed separately.
"""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from warpknee.bench.timing import machine, print_table, save
from warpknee.fe.device import init_warp, resolve_device
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.problem import StaticProblem
from warpknee.fe.solid import HexSolid, element_parameters
from warpknee.geometry.generators import box_mesh
from warpknee.model import Ogden


def _problem(n_dofs: int, device: str):
    # a k x k x k/2 block of elements with about n_dofs / 3 nodes
    k = min(range(2, 400), key=lambda k: abs(3 * (k + 1) ** 2 * (max(2, k // 2) + 1) - n_dofs))
    nz = max(2, k // 2)
    mesh = box_mesh((float(k), float(k), float(nz)), (k, k, nz), distortion=0.15, seed=4)
    model, params = element_parameters(mesh.n_elements, [(Ogden(E=12.0, nu=0.49), mesh.element_sets["all"])])
    p = mesh.points
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 2], 0.0)] = True
    prob = StaticProblem(HexSolid(mesh, model, params, device), fixed)
    prob.evaluate(np.zeros((mesh.n_nodes, 3)), prob.zero_loads(), want_tangent=True)
    prob.matrix.apply_dirichlet(prob.fixed_dev)
    b = np.zeros((mesh.n_nodes, 3))
    b[np.isclose(p[:, 2], float(nz)), 2] = -1.0
    return prob, wp.array(b, dtype=wp.vec3d, device=device)


def run_solver_bench(sizes=None, device="cpu", direct_limit=100_000, out=None, rtol=1e-8) -> dict:
    init_warp()
    device = resolve_device(device)
    sizes = sizes or [50_000, 300_000]
    rows, data = [], {"machine": machine(device), "rtol": rtol, "rows": []}
    for n in sizes:
        prob, rhs = _problem(n, device)
        dofs = 3 * prob.n
        variants = [
            ("pcg", {"preconditioner": "block-jacobi", "rtol": rtol}),
            ("pcg", {"preconditioner": "amg", "rtol": rtol}),
        ]
        if dofs <= direct_limit:
            variants.append(("direct", {}))
        x_ref = None
        for name, opts in variants:
            solver = make_linear_solver(name, **opts)
            t0 = time.perf_counter()
            solver.setup(prob.matrix, prob.near_null_space())
            wp.synchronize_device(device)
            t_setup = time.perf_counter() - t0
            x = wp.zeros_like(rhs)
            stats = solver.solve(rhs, x)
            label = f"{name} ({opts['preconditioner']})" if name == "pcg" else "direct (SuperLU)"
            xs = x.numpy()
            if x_ref is None:
                x_ref = xs
            diff = float(np.linalg.norm(xs - x_ref) / np.linalg.norm(x_ref))
            entry = {
                "dofs": dofs,
                "solver": label,
                "setup_s": t_setup,
                "solve_s": stats.seconds,
                "iterations": stats.iterations,
                "relative_residual": stats.relative_residual,
                "difference_to_first": diff,
            }
            data["rows"].append(entry)
            rows.append(
                [
                    f"{dofs:,}",
                    label,
                    f"{t_setup:.2f}",
                    f"{stats.seconds:.2f}",
                    str(stats.iterations),
                    f"{stats.seconds / max(stats.iterations, 1) * 1e3:.2f}",
                    f"{diff:.1e}",
                ]
            )
        if dofs > direct_limit:
            rows.append(
                [f"{dofs:,}", "direct (SuperLU)", "not run", f"over --direct-limit {direct_limit:,}", "", "", ""]
            )
    print_table(
        f"Linear solve, nearly incompressible block (nu = 0.49), rtol {rtol:g} ({data['machine']})",
        ["dofs", "solver", "setup (s)", "solve (s)", "iterations", "ms / iteration", "vs block-Jacobi"],
        rows,
        data=data,
    )
    save(out, data)
    return data
