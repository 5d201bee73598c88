"""``warpknee bench``: benchmarks that measure (they assert nothing) and write stamped JSON, and
``warpknee bench markdown`` turns that JSON into the tables of docs/benchmarks.md."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from warpknee.cli.common import add_config_options, add_dimension_option, add_model_option, jobs


def _sizes(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None


def add_parser(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks (they measure, they do not assert)")
    benches = b.add_subparsers(dest="bench", required=True, metavar="BENCH")

    def bench(name: str, help: str, sizes: str | None = None) -> argparse.ArgumentParser:
        p = benches.add_parser(name, help=help, description=help)
        p.add_argument("--device", default="cpu", help="Warp device, cpu or cuda:0")
        p.add_argument(
            "--out",
            default=None,
            metavar="FILE.json",
            help="also write the tables as JSON, stamped with date, commit, machine and Warp version",
        )
        if sizes:
            p.add_argument("--sizes", type=_sizes, default=None, help=sizes)
        p.set_defaults(func=run)
        return p

    k = bench(
        "kernels",
        "hexahedra per second for force and tangent, against a scikit-fem peer",
        "comma-separated element counts",
    )
    k.add_argument("--no-peer", action="store_true", help="skip the scikit-fem peer")
    s = bench("solver", "PCG (block-Jacobi, AMG) and the direct solver on elastic blocks", "comma-separated dof counts")
    s.add_argument(
        "--direct-limit",
        type=int,
        default=100_000,
        help="largest dof count for the direct solver (its fill grows fast in 3-D)",
    )
    bench("fibrils", "the fibril kernels and a cartilage slab with and without its network")
    c = bench(
        "contact", "mortar contact of two blocks: search, integration and the solve", "comma-separated element counts"
    )
    c.add_argument(
        "--augmentation",
        choices=("both", "off", "on"),
        default="both",
        help="without and with augmentation, or just one (to run them side by side)",
    )
    o = bench("ordering", "the direct solver's orderings and libraries on the knee's tangent")
    o.add_argument("--model", choices=("simplified", "refined"), default="simplified", help="the knee")
    o.add_argument(
        "--state",
        default=None,
        metavar="levels.partial.npz",
        help="the tangent at the state of a passive study's checkpoint",
    )
    o.add_argument("--no-superlu", action="store_true", help="PARDISO's rows only")
    st = benches.add_parser(
        "stance",
        help="a stance run measured instant by instant: time, iterations, factorisations, assembly, contact",
        description="A fresh stance run measured instant by instant (it asserts nothing): the wall time "
        "with the shared prestrain apart, Newton and linear iterations, factorisations and their seconds, "
        "assembly, contact and linear solves; --profile adds the profile's top entries. Writes "
        "OUT/bench.json (warpknee bench markdown) and the run in OUT/run (docs/benchmarks.md).",
    )
    st.add_argument("--cohort", default="normal", help="built-in cohort or a cohort file (docs/cohorts.md)")
    add_model_option(st)
    st.add_argument("--mode", choices=("local", "global"), default=None, help="default: the configuration's")
    st.add_argument("--instants", default=None, help="comma-separated %% of stance (default 0,5,25,50,75,100)")
    st.add_argument("--jobs", type=jobs, default=1, metavar="N", help="instants solved at once (default 1)")
    st.add_argument("--device", default=None, help="Warp device, cpu or cuda:0 (default: knee_run.device, cpu)")
    st.add_argument("--profile", action="store_true", help="profile the run (needs --jobs 1)")
    add_config_options(st, "stance")
    add_dimension_option(st)
    st.add_argument("--out", required=True, metavar="DIR", help="the benchmark's folder (a fresh one)")
    st.set_defaults(func=stance)
    m = benches.add_parser("markdown", help="the tables of benchmark JSON files as Markdown (docs/benchmarks.md)")
    m.add_argument("files", nargs="+", metavar="FILE.json", help="written by warpknee bench ... --out")
    m.set_defaults(func=markdown)


def run(args: argparse.Namespace) -> int:
    if args.bench == "contact":
        from warpknee.bench.contact import run_contact_bench

        augment = {"both": (False, True), "off": (False,), "on": (True,)}[args.augmentation]
        run_contact_bench(device=args.device, out=args.out, sizes=args.sizes, augment=augment)
    elif args.bench == "fibrils":
        from warpknee.bench.fibrils import run_fibril_bench

        run_fibril_bench(device=args.device, out=args.out)
    elif args.bench == "ordering":
        from warpknee.bench.ordering import run_ordering_bench

        run_ordering_bench(
            model=args.model, device=args.device, out=args.out, state=args.state, superlu=not args.no_superlu
        )
    elif args.bench == "kernels":
        from warpknee.bench.kernels import run_kernel_bench

        run_kernel_bench(sizes=args.sizes, device=args.device, peer=not args.no_peer, out=args.out)
    else:
        from warpknee.bench.solver import run_solver_bench

        run_solver_bench(sizes=args.sizes, device=args.device, direct_limit=args.direct_limit, out=args.out)
    return 0


def stance(args: argparse.Namespace) -> int:
    from warpknee.bench.stance import run_stance_bench
    from warpknee.cli.common import configured_knee, instants
    from warpknee.cli.stance import stance_configuration

    config = stance_configuration(args)
    run_stance_bench(
        configured_knee(config, args),
        args.cohort,
        instants(args.instants),
        args.out,
        config.driver_options(),
        jobs=args.jobs,
        profile=args.profile,
    )
    return 0


def markdown(args: argparse.Namespace) -> int:
    from warpknee.bench.timing import markdown as tables

    for name in args.files:
        path = Path(name)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such benchmark file")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not a benchmark's JSON ({exc})") from None
        print(tables(data))
    return 0
