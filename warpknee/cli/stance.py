"""``warpknee stance``: the main job, muscle forces and the knee's response through stance."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from warpknee.cli.common import (
    add_config_options,
    add_dimension_option,
    add_model_option,
    configured_knee,
    instants,
    jobs,
    knee_configuration,
)


def add_parser(sub) -> None:
    st = sub.add_parser(
        "stance",
        help="the main job: muscle forces and the knee's response through stance",
        description="Muscle forces and the knee's passive response at instants of stance "
        "(docs/stance.md). Numerics and modelling choices come from --config and "
        "--set (warpknee config show stance).",
    )
    st.add_argument("--cohort", default="normal", help="built-in cohort or a cohort file (docs/cohorts.md)")
    add_model_option(st)
    st.add_argument(
        "--mode",
        choices=("local", "global"),
        default=None,
        help="the equations the muscles balance: local (knee and ankle) or global (hip too; the "
        "default, or the configuration's instant.mode)",
    )
    st.add_argument("--instants", default=None, help="comma-separated %% of stance (default 0,5,25,50,75,100)")
    st.add_argument("--device", default=None, help="Warp device, cpu or cuda:0 (default: knee_run.device, cpu)")
    add_config_options(st, "stance")
    add_dimension_option(st)
    st.add_argument("--out", default=None, help="output folder (default runs/stance-<cohort>-<mode>-<model>)")
    st.add_argument(
        "--resume",
        action="store_true",
        help="keep the instants a previous run finished, go on from the last muscle step of an unfinished one",
    )
    st.add_argument(
        "--start-from",
        default=None,
        metavar="DIR",
        help="start each instant from the final state a finished stance run of the same cohort and "
        "options kept of it (DIR/instants/stance_PPP.state.npz), on another mesh of this knee: "
        "the refined knee from the simplified one's solution (docs/stance.md)",
    )
    st.add_argument(
        "--jobs",
        type=jobs,
        default="auto",
        metavar="N",
        help="instants solved at once, each in its own process (default auto: one per core, no "
        "more than the instants, memory allowing; 1: in turn, in one process)",
    )
    st.add_argument("--no-figures", action="store_true", help="write no figures")
    st.add_argument("--verbose", action="store_true", help="a line for every FE solve (long runs: the refined knee)")
    st.add_argument("--json", action="store_true", help="print summary.json")
    st.set_defaults(func=run, out_is_folder=True)


def stance_configuration(args: argparse.Namespace):
    """The stance configuration of ``--config``, ``--set``, ``--device`` and ``--mode``."""
    config = knee_configuration("stance", args)
    return config if args.mode is None else config.with_values("instant", mode=args.mode)


def run(args: argparse.Namespace) -> int:
    from warpknee.studies.stance import run_stance

    config = stance_configuration(args)
    options = config.driver_options()
    cohort_tag = Path(args.cohort).stem
    out = Path(args.out or f"runs/stance-{cohort_tag}-{options.mode}-{args.model}")
    the_knee = configured_knee(config, args)
    summary = run_stance(
        the_knee,
        args.cohort,
        instants(args.instants),
        out,
        options,
        resume=args.resume,
        figures=not args.no_figures,
        verbose=args.verbose,
        jobs=args.jobs,
        start_from=args.start_from,
        config_source=config.source,
    )
    if args.json:
        print(json.dumps(summary, indent=2))
    failed = [i["stance_pct"] for i in summary["instants"] if not i["converged"]]
    print(
        f"wrote {out / 'summary.json'}, tables in {out / 'tables'}, fields in {out / 'fields'}"
        + (f", figures in {out / 'figures'}" if not args.no_figures else "")
    )
    if failed:
        print(f"not converged: {', '.join(f'{p:g}' for p in failed)} % (see their 'message' in summary.json)")
        return 1
    return 0
