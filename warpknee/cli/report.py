"""``warpknee report DIR``: a finished run's tables and figures drawn again, nothing solved."""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser(
        "report",
        help="draw a finished run's tables and figures again, without solving",
        description="The tables and figures of a finished run drawn again from the files it "
        "wrote (nothing is solved): a study of cases (comparison.csv, comparison.json, "
        "figures/comparison.png and every case's stance tables and figures), a stance run, a "
        "compression or flexion study, a laxity study or a validation. Pressure maps need the "
        "solved state and are drawn only by the run.",
    )
    p.add_argument("folder", metavar="DIR", help="the run's output folder (its --out)")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from warpknee.report.redraw import as_json, describe, redraw

    written = redraw(args.folder)
    print(as_json(written) if args.json else f"{args.folder}:\n{describe(written)}")
    return 0
