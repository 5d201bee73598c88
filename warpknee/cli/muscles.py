"""``warpknee muscles``: static optimisation of a cohort with the rigid-knee model (docs/muscles.md)."""

from __future__ import annotations

import argparse
import json


def add_parser(sub) -> None:
    m = sub.add_parser("muscles", help="static optimisation of a cohort with the rigid-knee model")
    m.add_argument("--cohort", default="normal", help="built-in cohort name or a cohort file (docs/cohorts.md)")
    m.add_argument("--mode", choices=("local", "global"), default="global")
    m.add_argument("--instants", default=None, help="comma-separated %% of stance (default: all)")
    m.add_argument("--muscles", action="store_true", help="one column per muscle instead of per group")
    m.add_argument("--check", action="store_true", help="also solve with cvxpy/Clarabel and report the difference")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from warpknee.gait import load_cohort
    from warpknee.gait.muscle_forces import cohort_muscle_forces, format_table

    cohort = load_cohort(args.cohort)
    instants = [float(v) for v in args.instants.split(",")] if args.instants else None
    rows = cohort_muscle_forces(cohort, args.mode, instants, check=args.check)
    if args.json:
        print(json.dumps([r.__dict__ for r in rows], indent=2))
        return 0
    print(f"Muscle forces (N), cohort {cohort.name}, {args.mode} mode, rigid-knee lever arms")
    print(format_table(rows, by_group=not args.muscles))
    return 0
