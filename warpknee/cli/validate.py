"""``warpknee validate``: the knee alone against published cadaver experiments (METHOD section 8)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from warpknee.cli.common import (
    add_config_options,
    add_dimension_option,
    add_model_option,
    configured_knee,
    knee_configuration,
)


def add_parser(sub) -> None:
    v = sub.add_parser(
        "validate",
        help="the knee against published cadaver experiments (docs/validation.md)",
        description="Compress the knee at full extension to the loads of the published cadaver "
        "experiments and print each quantity beside its published range and source "
        "(docs/validation.md). Exits with status 1 when a range is missed.",
    )
    add_model_option(v)
    v.add_argument("--device", default=None, help="Warp device, cpu or cuda:0 (default: knee_run.device, cpu)")
    add_config_options(v, "validate")
    add_dimension_option(v)
    v.add_argument("--out", default=None, help="output folder (default: runs/validate-<model>)")
    v.add_argument("--resume", action="store_true", help="go on from the last load an interrupted run finished")
    v.add_argument(
        "--start-from",
        default=None,
        metavar="DIR",
        help="start each load from the state a validation of this knee on another mesh (its --out DIR) "
        "reached there: validate the simplified knee first, then the refined one from it",
    )
    v.add_argument("--json", action="store_true", help="print validation.json")
    v.set_defaults(func=run, out_is_folder=True)


def run(args: argparse.Namespace) -> int:
    from warpknee.studies.validate import coupled_motion_table, run_validation, validation_table

    config = knee_configuration("validate", args)
    out = Path(args.out or f"runs/validate-{args.model}")
    the_knee = configured_knee(config, args)
    record = run_validation(
        the_knee, out, config["knee_run"], resume=args.resume, config_source=config.source, start_from=args.start_from
    )
    if args.json:
        print(json.dumps(record, indent=2))
    print(validation_table(record))
    print("\nThe tibia's coupled motion (femur frame; no criterion):\n")
    print(coupled_motion_table(record))
    print(f"{record['holds']} of {record['of']} hold; wrote {out / 'validation.json'} and {record['figure']}")
    return 0 if record["holds"] == record["of"] else 1
