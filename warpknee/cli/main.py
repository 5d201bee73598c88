"""The ``warpknee`` command."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _solve(args: argparse.Namespace) -> int:
    from warpknee.deck.run import run_deck

    result = run_deck(args.deck, args.out, device=args.device)
    out = Path(args.out)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        sol = result["solver"]
        print(f"{result['title']}: {result['status']} in {sol['time_s']:.2f} s "
              f"({sol['newton_iterations']} Newton, {sol['linear_iterations']} linear iterations)")  # fmt: skip
        for name, r in result["reactions"].items():
            fx, fy, fz = r["force_N"]
            print(f"  reaction on {name:<12s} [{fx:10.4f} {fy:10.4f} {fz:10.4f}] N")
        for name, b in result["rigid"].items():
            fx, fy, fz = b["force_N"]
            mx, my, mz = b["moment_Nmm"]
            print(f"  body {name:<12s} force [{fx:10.4f} {fy:10.4f} {fz:10.4f}] N, "
                  f"moment [{mx:10.2f} {my:10.2f} {mz:10.2f}] N mm")  # fmt: skip
        for name, sp in result["springs"].items():
            print(f"  ligament {name:<8s} {sp['force_N']:10.3f} N at strain {100 * sp['strain']:7.3f} %")
        written = [str(out / f) for f in ("result.json", "fields.vtu") if (out / f).exists()]
        print(f"  wrote {' and '.join(written)}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.what == "contact":
        from warpknee.bench.contact import run_contact_bench

        augment = {"both": (False, True), "off": (False,), "on": (True,)}[args.augmentation]
        run_contact_bench(device=args.device, out=args.out, sizes=args.sizes, augment=augment)
        return 0
    if args.what == "fibrils":
        from warpknee.bench.fibrils import run_fibril_bench

        run_fibril_bench(device=args.device, out=args.out)
        return 0
    if args.what == "ordering":
        from warpknee.bench.ordering import run_ordering_bench

        run_ordering_bench(
            model=args.model, device=args.device, out=args.out, state=args.state, superlu=not args.no_superlu
        )
        return 0
    if args.what == "kernels":
        from warpknee.bench.kernels import run_kernel_bench

        run_kernel_bench(sizes=args.sizes, device=args.device, peer=not args.no_peer, out=args.out)
    else:
        from warpknee.bench.solver import run_solver_bench

        run_solver_bench(sizes=args.sizes, device=args.device, direct_limit=args.direct_limit, out=args.out)
    return 0


def _muscles(args: argparse.Namespace) -> int:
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="warpknee", description="Knee biomechanics in gait with Warp FE kernels.")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("solve", help="solve a TOML deck (docs/decks.md)")
    s.add_argument("deck", help="path to DECK.toml")
    s.add_argument("--out", required=True, help="output folder for result.json and fields.vtu")
    s.add_argument("--device", default=None, help="Warp device (default: the deck's, else cpu)")
    s.add_argument("--json", action="store_true", help="print result.json to stdout")
    s.set_defaults(func=_solve)
    m = sub.add_parser("muscles", help="static optimisation of a cohort with the rigid-knee model")
    m.add_argument("--cohort", default="normal", help="built-in cohort name or a cohort file (docs/cohorts.md)")
    m.add_argument("--mode", choices=("local", "global"), default="global")
    m.add_argument("--instants", default=None, help="comma-separated %% of stance (default: all)")
    m.add_argument("--muscles", action="store_true", help="one column per muscle instead of per group")
    m.add_argument("--check", action="store_true", help="also solve with cvxpy/Clarabel and report the difference")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=_muscles)
    b = sub.add_parser("bench", help="benchmarks (they measure, they do not assert)")
    b.add_argument("what", choices=("kernels", "solver", "fibrils", "contact", "ordering"))
    b.add_argument("--model", choices=("simplified", "refined"), default="simplified", help="knee (ordering)")
    b.add_argument("--sizes", type=lambda v: [int(x) for x in v.split(",")], default=None,
                   help="comma-separated sizes (elements: kernels, contact; dofs: solver)")  # fmt: skip
    b.add_argument("--device", default="cpu")
    b.add_argument(
        "--state",
        default=None,
        help="ordering: the tangent at the state of a passive study's checkpoint (levels.partial.npz)",
    )
    b.add_argument("--no-superlu", action="store_true", help="ordering: PARDISO's rows only")
    b.add_argument("--no-peer", action="store_true", help="skip the scikit-fem peer (kernels)")
    b.add_argument(
        "--direct-limit",
        type=int,
        default=100_000,
        help="largest dof count for the direct solver (SuperLU fill grows fast in 3-D)",
    )
    b.add_argument("--augmentation", choices=("both", "off", "on"), default="both",
                   help="contact: without and with augmentation, or just one (to run them side by side)")  # fmt: skip
    b.add_argument("--out", default=None, help="also write the table as JSON here")
    b.set_defaults(func=_bench)
    from warpknee.cli.knee_commands import add_commands

    add_commands(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, RuntimeError, FileNotFoundError, KeyError) as exc:
        print(f"warpknee: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
