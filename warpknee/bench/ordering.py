"""``warpknee bench ordering``: the direct solver's fill-reducing orderings on a knee tangent.

The tangent is the knee's at its first prestrain Newton iteration (the ligaments at a quarter
of their reference strain, the 20 N preload), the matrix the studies factorise first. Each
ordering factorises that same matrix in turn, ``repeat`` times, alternating, so that both see
the same load on a shared machine: nested dissection (METIS on the nonzero 3x3 blocks) and
SuperLU's minimum degree on A^T + A, both in SuperLU's symmetric mode.
"""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from warpknee.fe.device import init_warp, resolve_device
from warpknee.fe.linear.direct import DirectSolver

from .timing import machine, print_table, save

ORDERINGS = ("nested-dissection", "MMD_AT_PLUS_A")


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
    times: dict[str, list[float]] = {o: [] for o in ORDERINGS}
    fill: dict[str, int] = {}
    residual: dict[str, float] = {}
    for _ in range(repeat):
        for ordering in ORDERINGS:
            solver = DirectSolver(ordering=ordering)
            t0 = time.perf_counter()
            solver.setup(matrix)  # the host copy, the ordering and the factorisation
            times[ordering].append(time.perf_counter() - t0)
            fill[ordering] = solver.last_fill
            x = wp.zeros_like(rhs)
            residual[ordering] = solver.solve(rhs, x).relative_residual
    rows = []
    base = min(times["MMD_AT_PLUS_A"])
    for ordering in ORDERINGS:
        best = min(times[ordering])
        data["rows"].append({"ordering": ordering, "fill": fill[ordering], "factor_s": times[ordering],
                             "relative_residual": residual[ordering]})  # fmt: skip
        rows.append([ordering, f"{fill[ordering]:,}", f"{best:.2f}", ", ".join(f"{t:.2f}" for t in times[ordering]),
                     f"{base / best:.2f}", f"{residual[ordering]:.1e}"])  # fmt: skip
    title = f"Factorising the {model} knee's first tangent ({data['dofs']:,} dofs; {data['machine']})"
    header = ["ordering", "fill (L + U)", "best (s)", "each (s)", "speed-up", "relative residual"]
    print_table(title, header, rows)
    save(out, data)
    return data
