"""``warpknee bench ordering``: the direct solver's backends and orderings on a knee tangent.

The tangent is the knee's at its first prestrain Newton iteration (the ligaments at a quarter
of their reference strain, the 20 N preload), the matrix the studies factorise first. Each
variant factorises that same matrix in turn, ``repeat`` times, alternating, so that all see
the same load on a shared machine: SuperLU in its symmetric mode with nested dissection (METIS
on the nonzero 3x3 blocks) and with its minimum degree on A^T + A, and MKL's PARDISO (where
installed) with its analysis and with the analysis of the previous factorisation kept. The
fill counts L and U for SuperLU, L for PARDISO's symmetric factorisation.
"""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from warpknee.fe.device import init_warp, resolve_device
from warpknee.fe.linear import pardiso
from warpknee.fe.linear.direct import DirectSolver

from .timing import machine, print_table, save

# (label, DirectSolver options); PARDISO's second label refactorises with its analysis kept,
# as Newton does while the pattern stays
VARIANTS = (
    ("SuperLU, nested dissection", {"backend": "superlu", "ordering": "nested-dissection"}),
    ("SuperLU, minimum degree", {"backend": "superlu", "ordering": "MMD_AT_PLUS_A"}),
    ("PARDISO, with analysis", {"backend": "pardiso"}),
    ("PARDISO, analysis kept", {"backend": "pardiso"}),
)


def knee_tangent(model: str, device: str = "cpu"):
    """The knee's first prestrain tangent (Dirichlet rows applied) and a right-hand side."""
    from warpknee.knee import Knee
    from warpknee.studies.knee_state import KneeRun, KneeRunOptions

    run = KneeRun.start(Knee.parametric(model), KneeRunOptions(device=device))
    prob = run.layout.problem
    target = run.loads(axial_N=run.options.preload_N)
    target.prestrain = 0.25
    ev = prob.evaluate(run.solver.u, target, want_tangent=True)
    prob.matrix.apply_dirichlet(prob.fixed_dev)
    rhs = np.where(prob.fixed, 0.0, -ev.residual)
    return prob.matrix, wp.array(rhs, dtype=wp.vec3d, device=device)


def run_ordering_bench(model: str = "simplified", repeat: int = 2, device: str = "cpu", out=None) -> dict:
    init_warp()
    device = resolve_device(device)
    matrix, rhs = knee_tangent(model, device)
    data = {"machine": machine(device), "model": model, "dofs": 3 * matrix.n, "rows": []}
    variants = [v for v in VARIANTS if v[1]["backend"] == "superlu" or pardiso.available()]
    times: dict[str, list[float]] = {label: [] for label, _ in variants}
    fill: dict[str, int] = {}
    residual: dict[str, float] = {}
    for _ in range(repeat):
        kept = None
        for label, options in variants:
            # the same solver given the same matrix again: PARDISO's numeric phase only
            solver = kept if label == "PARDISO, analysis kept" else DirectSolver(**options)
            kept = solver
            t0 = time.perf_counter()
            solver.setup(matrix)  # the host copy, the ordering and the factorisation
            times[label].append(time.perf_counter() - t0)
            fill[label] = solver.last_fill
            x = wp.zeros_like(rhs)
            residual[label] = solver.solve(rhs, x).relative_residual
    rows = []
    base = min(times["SuperLU, minimum degree"])
    for label, _ in variants:
        best = min(times[label])
        data["rows"].append({"variant": label, "fill": fill[label], "factor_s": times[label],
                             "relative_residual": residual[label]})  # fmt: skip
        rows.append([label, f"{fill[label]:,}", f"{best:.2f}", ", ".join(f"{t:.2f}" for t in times[label]),
                     f"{base / best:.2f}", f"{residual[label]:.1e}"])  # fmt: skip
    title = f"Factorising the {model} knee's first tangent ({data['dofs']:,} dofs; {data['machine']})"
    header = ["solver, ordering", "fill (factor)", "best (s)", "each (s)", "speed-up", "relative residual"]
    print_table(title, header, rows)
    save(out, data)
    return data
