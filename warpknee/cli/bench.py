"""``warpknee bench``: benchmarks that measure (they assert nothing) and write JSON (docs/benchmarks.md)."""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks (they measure, they do not assert)")
    b.add_argument("what", choices=("kernels", "solver", "fibrils", "contact", "ordering"))
    b.add_argument("--model", choices=("simplified", "refined"), default="simplified", help="knee (ordering)")
    b.add_argument(
        "--sizes",
        type=lambda v: [int(x) for x in v.split(",")],
        default=None,
        help="comma-separated sizes (elements: kernels, contact; dofs: solver)",
    )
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
    b.add_argument(
        "--augmentation",
        choices=("both", "off", "on"),
        default="both",
        help="contact: without and with augmentation, or just one (to run them side by side)",
    )
    b.add_argument("--out", default=None, help="also write the table as JSON here")
    b.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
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
