"""Muscle forces of a cohort by static optimisation with a rigid knee (no FE), checked against
cvxpy: the estimate the FE iteration starts from.

    python examples/muscles.py                     # the normal cohort, global mode
    python examples/muscles.py severe-oa local

Prints the muscle groups' forces per instant and the largest difference between SLSQP and cvxpy.
"""

import sys

from warpknee.gait import load_cohort
from warpknee.gait.muscle_forces import cohort_muscle_forces, format_table


def main(cohort: str = "normal", mode: str = "global", instants: list[float] | None = None) -> list:
    rows = cohort_muscle_forces(load_cohort(cohort), mode, instants, check=True)
    print(f"Muscle forces (N), cohort {cohort}, {mode} mode, rigid-knee lever arms")
    print(format_table(rows))
    print(f"largest SLSQP - cvxpy difference: {max(r.cvxpy_difference for r in rows):.1e} of the largest force")
    return rows


if __name__ == "__main__":
    main(*sys.argv[1:3])
