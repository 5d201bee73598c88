"""Muscle forces of a whole cohort with the rigid-knee model: tables and timings."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpknee.gait.cohort import Cohort
from warpknee.msk.lever_arms import RigidKnee
from warpknee.msk.muscles import muscle_table
from warpknee.msk.optimize import OptimizationOptions, build_moment_problem, solve_cvxpy, solve_slsqp


@dataclass
class InstantForces:
    stance_pct: float
    forces_N: dict[str, float]
    iterations: int
    seconds: float
    cvxpy_difference: float | None  # max |F_slsqp - F_cvxpy| / max |F|


def cohort_muscle_forces(
    cohort: Cohort, mode: str, instants=None, check: bool = False, options: OptimizationOptions | None = None
) -> list[InstantForces]:
    knee = RigidKnee()
    out = []
    for pct in instants if instants is not None else sorted(cohort.instants):
        ins = cohort.instant(pct)
        prob = build_moment_problem(
            ins.pose,
            ins.hip_moment,
            ins.knee_moment,
            ins.ankle_dorsiflexion_moment_Nm,
            mode,
            knee=knee,
            options=options,
        )
        sol = solve_slsqp(prob)
        diff = None
        if check:
            ref = solve_cvxpy(prob)
            diff = float(np.abs(sol.forces_N - ref.forces_N).max() / max(np.abs(ref.forces_N).max(), 1e-12))
        out.append(InstantForces(pct, sol.as_dict(), sol.iterations, sol.seconds, diff))
    return out


def group_totals(forces: dict[str, float]) -> dict[str, float]:
    table = muscle_table()
    totals: dict[str, float] = {}
    for name, f in forces.items():
        totals[table[name].group] = totals.get(table[name].group, 0.0) + f
    return totals


def format_table(rows: list[InstantForces], by_group: bool = True) -> str:
    # columns in the muscle table's order (groups by their first muscle)
    order = list(dict.fromkeys(m.group if by_group else m.name for m in muscle_table().values()))
    present = {k for r in rows for k in (group_totals(r.forces_N) if by_group else r.forces_N)}
    keys = [k for k in order if k in present]
    head = ["% stance", *keys, "SQP it.", "ms"]
    if rows and rows[0].cvxpy_difference is not None:
        head.append("vs cvxpy")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        vals = group_totals(r.forces_N) if by_group else r.forces_N
        cells = [
            f"{r.stance_pct:g}",
            *(f"{vals.get(k, 0.0):.0f}" for k in keys),
            str(r.iterations),
            f"{1e3 * r.seconds:.1f}",
        ]
        if r.cvxpy_difference is not None:
            cells.append(f"{r.cvxpy_difference:.1e}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
