"""``warpknee bench ordering``: the direct solver's backends and orderings on a knee tangent.

The tangent is the knee's at its first prestrain Newton iteration (the ligaments at a quarter
of their reference strain, the 20 N preload), the matrix the studies factorise first, or, with
``state``, the tangent at the state a passive study's checkpoint holds (``levels.partial.npz``
of ``warpknee study compression|flexion``, written after every level): a loaded tangent, not
symmetric where the mortar terms of the overlaps' motion enter. Each variant factorises that
same matrix in turn, ``repeat`` times, alternating, so that all see the same load on a shared
machine, and solves one right-hand side with it: SuperLU in its symmetric mode with nested
dissection (METIS on the nonzero 3x3 blocks) and with its minimum degree on A^T + A, and MKL's
PARDISO (where installed) with its analysis and with the analysis of the previous
factorisation kept, in double precision and in mixed precision (a float32 factor whose answer
is refined in float64 to 1e-10, the solver's default; its solve column includes the
refinement). The fill counts L and U for SuperLU and for PARDISO's LU of a
non-symmetric tangent, L for PARDISO's symmetric factorisation.
"""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from warpknee.bench.timing import machine, print_table, save
from warpknee.fe.device import init_warp, resolve_device
from warpknee.fe.linear import pardiso
from warpknee.fe.linear.direct import DirectSolver
from warpknee.knee.model import Knee
from warpknee.knee.options import KneeRunOptions
from warpknee.knee.run import KneeRun
from warpknee.store.checkpoint import read_checkpoint

# (label, DirectSolver options); PARDISO's second label refactorises with its analysis kept,
# as Newton does while the pattern stays
VARIANTS = (
    ("SuperLU, nested dissection", {"backend": "superlu", "ordering": "nested-dissection"}),
    ("SuperLU, minimum degree", {"backend": "superlu", "ordering": "MMD_AT_PLUS_A"}),
    ("PARDISO, with analysis", {"backend": "pardiso", "precision": "double"}),
    ("PARDISO, analysis kept", {"backend": "pardiso", "precision": "double"}),
    ("PARDISO mixed precision, with analysis", {"backend": "pardiso", "precision": "mixed"}),
    ("PARDISO mixed precision, analysis kept", {"backend": "pardiso", "precision": "mixed"}),
)


def knee_tangent(model: str, device: str = "cpu", state: str | None = None):
    """The knee's first prestrain tangent, or with ``state`` its tangent at the state of a
    passive study's checkpoint (Dirichlet rows applied), and the right-hand side (the
    residual's negative; at a converged state, unit loads on the free dofs)."""

    run = KneeRun.start(Knee.parametric(model), KneeRunOptions(device=device))
    prob = run.layout.problem
    if state is None:
        target = run.loads(axial_N=run.options.preload_N)
        target.prestrain = 0.25
        u = run.solver.u
    else:
        arrays, _ = read_checkpoint(state)
        if "u" not in arrays or arrays["u"].shape != run.solver.u.shape:
            raise ValueError(
                f"{state}: not a passive study's checkpoint of the {model} knee (field 'u' of shape "
                f"{run.solver.u.shape} expected)"
            )
        run.restore(arrays)
        target, u = run.solver.loads, run.solver.u
    ev = prob.evaluate(u, target, want_tangent=True)
    prob.matrix.apply_dirichlet(prob.fixed_dev)
    rhs = np.where(prob.fixed, 0.0, -ev.residual)
    if np.linalg.norm(rhs) <= 1e-3 * max(np.linalg.norm(ev.external), 1.0):  # converged: unit loads
        rhs = np.where(prob.fixed, 0.0, 1.0)
    return prob.matrix, wp.array(rhs, dtype=wp.vec3d, device=device)


def run_ordering_bench(
    model: str = "simplified",
    repeat: int = 2,
    device: str = "cpu",
    out=None,
    state: str | None = None,
    superlu: bool = True,
) -> dict:
    """Time each variant's factorisation and solve on the tangent (``knee_tangent``); print the
    table, save the figures to ``out`` (JSON). ``superlu`` False leaves SuperLU's rows out (on
    the refined knee's loaded tangents they take minutes)."""
    init_warp()
    device = resolve_device(device)
    matrix, rhs = knee_tangent(model, device, state)
    a = matrix.to_scipy_csc()
    symmetric = pardiso.StablePattern().is_symmetric(a, DirectSolver().symmetric_tolerance)
    data = {
        "machine": machine(device),
        "model": model,
        "dofs": 3 * matrix.n,
        "state": state,
        "symmetric": symmetric,
        "rows": [],
    }
    variants = [
        v
        for v in VARIANTS
        if (v[1]["backend"] == "superlu" and superlu) or (v[1]["backend"] == "pardiso" and pardiso.available())
    ]
    if not variants:
        raise RuntimeError("no variant to run: MKL is not installed and SuperLU was left out")
    times: dict[str, list[float]] = {label: [] for label, _ in variants}
    solves: dict[str, list[float]] = {label: [] for label, _ in variants}
    fill: dict[str, int] = {}
    residual: dict[str, float] = {}
    for _ in range(repeat):
        kept = None
        for label, options in variants:
            # the same solver given the same matrix again: PARDISO's numeric phase only
            solver = kept if label.endswith("analysis kept") else DirectSolver(**options)
            kept = solver
            t0 = time.perf_counter()
            solver.setup(matrix)  # the host copy, the ordering and the factorisation
            times[label].append(time.perf_counter() - t0)
            fill[label] = solver.last_fill
            x = wp.zeros_like(rhs)
            stats = solver.solve(rhs, x)
            solves[label].append(stats.seconds)
            residual[label] = stats.relative_residual
    rows = []
    total = {label: min(f + s for f, s in zip(times[label], solves[label], strict=True)) for label, _ in variants}
    base_label = "SuperLU, minimum degree" if "SuperLU, minimum degree" in total else variants[0][0]
    for label, _ in variants:
        data["rows"].append(
            {
                "variant": label,
                "fill": fill[label],
                "factor_s": times[label],
                "solve_s": solves[label],
                "relative_residual": residual[label],
            }
        )
        rows.append(
            [
                label,
                f"{fill[label]:,}",
                ", ".join(f"{t:.2f}" for t in times[label]),
                ", ".join(f"{t:.2f}" for t in solves[label]),
                f"{total[label]:.2f}",
                f"{total[base_label] / total[label]:.2f}",
                f"{residual[label]:.1e}",
            ]
        )
    which = "first tangent" if state is None else f"tangent at {state}"
    kind = "symmetric" if symmetric else "not symmetric"
    title = f"Factorising the {model} knee's {which} ({data['dofs']:,} dofs, {kind}; {data['machine']})"
    header = [
        "solver, ordering",
        "fill (factor)",
        "factor (s)",
        "solve (s)",
        "best factor + solve (s)",
        f"speed-up over {base_label}",
        "relative residual",
    ]
    print_table(title, header, rows, data=data)
    save(out, data)
    return data
