"""``warpknee study NAME``: the knee alone, level by level (one subparser per study)."""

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

START_FROM_LEVELS = ("all", "first")  # warpknee.studies.levels.START_FROM_LEVELS, without the FE stack


def add_parser(sub) -> None:
    s = sub.add_parser("study", help="knee studies: compression, flexion, laxity, muscle, and studies of cases")
    studies = s.add_subparsers(dest="study", required=True, metavar="STUDY")
    c = studies.add_parser(
        "compression",
        help="the knee at full extension under axial load, level by level",
        description="The knee alone at full extension under 0 to --max-force N of axial compression (docs/knee.md).",
    )
    c.add_argument("--max-force", type=float, default=None, help="N (default 2000, or compression.max_force_N)")
    c.add_argument("--levels", type=int, default=None, help="load levels (default 8, or compression.levels)")
    _common(c, "compression")
    c.set_defaults(func=run, out_is_folder=True)
    f = studies.add_parser(
        "flexion",
        help="passive flexion from 0 to --max-angle degrees",
        description="The knee alone flexed passively (docs/knee.md).",
    )
    f.add_argument("--max-angle", type=float, default=None, help="degrees (default 90, or flexion.max_angle_deg)")
    f.add_argument(
        "--step", type=float, default=None, help="degrees between reported angles (default 15, or flexion.step_deg)"
    )
    _common(f, "flexion")
    f.set_defaults(func=run, out_is_folder=True)
    lax = studies.add_parser(
        "laxity",
        help="drawer, varus-valgus and rotation laxity at 0, 30, 60 and 90 degrees",
        description="The knee's laxity tests (METHOD section 8): at each flexion angle, an anterior "
        "and a posterior drawer force, a varus and a valgus moment, an internal and an external "
        "rotation moment on the tibia, each from the unloaded state with the other degrees of "
        "freedom free; the motion, every ligament's force and each structure's share of the "
        "restraint (docs/knee.md).",
    )
    lax.add_argument(
        "--angles",
        default=None,
        help="flexion angles, degrees, comma-separated (default 0,30,60,90, or laxity.angles_deg)",
    )
    _knee_options(lax, "laxity")
    lax.set_defaults(func=run_laxity_command, out_is_folder=True)
    mus = studies.add_parser(
        "muscle",
        help="the knee alone under one muscle group's force, 0 to 1000 N, at 0-90 degrees",
        description="The knee alone under one muscle group's force (METHOD 7): at each flexion "
        "angle, prestrained and flexed passively, the group's force raised from 0 in levels, "
        "split over its muscles by PCSA, each along its line; the flexion moment, the effective "
        "lever arm, every ligament bundle's force, the tibia's motion and the contact per level "
        "(docs/knee.md).",
    )
    mus.add_argument("--group", default=None, help="gastrocnemius (default), quadriceps or hamstrings")
    mus.add_argument("--max-force", type=float, default=None, help="N (default 1000, or muscle.max_force_N)")
    mus.add_argument("--levels", type=int, default=None, help="force levels (default 4, or muscle.levels)")
    mus.add_argument(
        "--angles",
        default=None,
        help="flexion angles, degrees, comma-separated (default 0,15,...,90, or muscle.angles_deg)",
    )
    mus.add_argument(
        "--held", default=None, help="knee rotations held at 0: none (default), adduction, internal or both"
    )
    _knee_options(mus, "muscle")
    mus.set_defaults(func=run_muscle_command, out_is_folder=True)
    r = studies.add_parser(
        "run",
        help="a study file's cases, each a stance run, compared",
        description="The cases of a study file (TOML: a base and [[case]] tables overriding its "
        "cohort, model, instants, configuration sections and gait; docs/studies.md), each solved "
        "as a stance run in OUT/cases/NAME, then compared in OUT/comparison.csv and "
        "comparison.json. Running it again goes on from every finished case and instant.",
    )
    r.add_argument("file", metavar="FILE.toml", help="the study file")
    _case_options(r)
    r.set_defaults(func=run_file_command, out_is_folder=True)
    for name, about in BUILTIN_ABOUT.items():
        words = about.replace("%", "%%")  # argparse formats its help texts with %
        b = studies.add_parser(
            name,
            help=words,
            description=f"The built-in study {name} (METHOD 7): {about}. Its study file: warpknee "
            f"study show {name} (docs/studies.md). Running it again goes on from every finished case and instant.",
        )
        _case_options(b)
        b.set_defaults(func=run_file_command, file=None, builtin=name, out_is_folder=True)
    show = studies.add_parser("show", help="print a built-in study's file, to copy and change")
    show.add_argument("name", choices=tuple(BUILTIN_ABOUT), help="the built-in study")
    show.set_defaults(func=show_command)


# the built-in studies (warpknee/data/studies), one line each
BUILTIN_ABOUT = {
    "oa": "normal against severe-OA gait, and the OA gait on knees with degraded tissues",
    "adduction": "the knee's adduction angle +-1.5 deg and adduction moment +-50 %, one at a time",
    "gastrocnemius": "Min-G, Ref-G and Max-G at 75 % of stance, and without the soleus",
    "refinement": "the six instants on the simplified and the refined knee",
}


def _case_options(r: argparse.ArgumentParser) -> None:
    """What a study of cases takes: where, how many at once, on which cluster."""
    r.add_argument("--out", default=None, help="output folder (default: runs/study-<name>)")
    r.add_argument(
        "--instants",
        default=None,
        help="every case at these instants, stance %%, comma-separated (default: the file's)",
    )
    r.add_argument("--jobs", type=int, default=1, help="cases solved at once, each in its own process (default 1)")
    r.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="send the cases to the Dask distributed scheduler at ADDRESS (tcp://host:8786) instead "
        "(needs the cluster extra: pip install 'warpknee[cluster]')",
    )
    r.add_argument("--figures", action="store_true", help="draw each case's stance figures too")
    r.add_argument("--verbose", action="store_true", help="a line for every FE solve")
    r.add_argument("--json", action="store_true", help="print summary.json")


def _knee_options(p: argparse.ArgumentParser, name: str) -> None:
    """What every study takes: the knee, its device and dimensions, the configuration, the
    output folder and --json."""
    add_model_option(p)
    p.add_argument("--device", default=None, help="Warp device, cpu or cuda:0 (default: knee_run.device, cpu)")
    add_config_options(p, name)
    add_dimension_option(p)
    p.add_argument("--out", default=None, help=f"output folder (default: runs/{name}-<model>)")
    p.add_argument("--json", action="store_true", help="print summary.json")


def _common(p: argparse.ArgumentParser, name: str) -> None:
    _knee_options(p, name)
    p.add_argument("--resume", action="store_true", help="go on from the last level an interrupted run finished")
    p.add_argument(
        "--start-from",
        default=None,
        metavar="DIR",
        help="start each level from the state the same study on another mesh (its --out DIR) kept "
        "there: run the simplified study first, then the refined one from it",
    )
    p.add_argument(
        "--start-from-levels",
        choices=START_FROM_LEVELS,
        default="all",
        help="which levels start from --start-from's states: all (the default), or first (the "
        "prestrain or 0 deg; the others along this knee's own path)",
    )
    p.add_argument(
        "--other-dimensions",
        action="store_true",
        help="let --start-from's states be of a knee of other dimensions: they are only where each "
        "level's solves start, and the dimensions that differ are kept in summary.json",
    )
    p.add_argument("--verbose", action="store_true", help="a line for every FE solve (long runs: the refined knee)")


def run(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from warpknee.studies.compression import run_compression
    from warpknee.studies.flexion import run_flexion

    name = args.study
    config = knee_configuration(name, args)
    if name == "compression":
        plan = {"max_force_N": args.max_force, "levels": args.levels}
    else:
        plan = {"max_angle_deg": args.max_angle, "step_deg": args.step}
    config = config.with_values(name, **{k: v for k, v in plan.items() if v is not None})
    out = Path(args.out or f"runs/{name}-{args.model}")
    the_knee = configured_knee(config, args)
    runner = run_compression if name == "compression" else run_flexion
    summary = runner(
        the_knee,
        out,
        **asdict(config[name]),
        options=config["knee_run"],
        resume=args.resume,
        verbose=args.verbose,
        start_from=args.start_from,
        start_from_levels=args.start_from_levels,
        other_dimensions=args.other_dimensions,
        config_source=config.source,
    )
    return _report(args, summary, f"{out / 'summary.json'}, {out / 'levels.csv'} and figures in {out / 'figures'}")


def _report(args: argparse.Namespace, summary: dict, wrote: str) -> int:
    """Print what a study wrote (and summary.json with --json); exit status 1 if it stopped early."""
    if args.json:
        print(json.dumps(summary, indent=2))
    print(f"wrote {wrote}")
    if not summary["meta"]["completed"]:
        print(f"stopped early: {summary['meta']['message']}")
    return 0 if summary["meta"]["completed"] else 1


def _angles(text: str, study: str = "laxity") -> tuple[float, ...]:
    try:
        return tuple(float(a) for a in text.split(","))
    except ValueError:
        raise SystemExit(f"warpknee study {study}: --angles {text!r}: expected degrees separated by commas") from None


def run_laxity_command(args: argparse.Namespace) -> int:
    from warpknee.studies.laxity import run_laxity

    config = knee_configuration("laxity", args)
    if args.angles is not None:
        try:
            config = config.with_values("laxity", angles_deg=_angles(args.angles))
        except ValueError as exc:
            raise SystemExit(f"warpknee study laxity: --angles {args.angles!r}: {exc}") from None
    out = Path(args.out or f"runs/laxity-{args.model}")
    the_knee = configured_knee(config, args)
    summary = run_laxity(the_knee, out, config["laxity"], config["knee_run"], config_source=config.source)
    return _report(args, summary, f"{out / 'summary.json'} and {out / 'figures' / 'laxity.png'}")


def run_file_command(args: argparse.Namespace) -> int:
    """``warpknee study run FILE`` and ``warpknee study NAME``: exit status 1 when a case failed
    or an instant did not converge."""
    from warpknee.cli.common import instants
    from warpknee.studies.study_file import read_builtin_study, read_study
    from warpknee.studies.study_run import run_study_file

    command = f"warpknee study {getattr(args, 'builtin', None) or 'run'}"
    if args.jobs < 1:
        raise SystemExit(f"{command}: --jobs {args.jobs}: expected at least 1")
    study = read_builtin_study(args.builtin) if getattr(args, "builtin", None) else read_study(args.file)
    if args.instants is not None:
        study = study.at_instants(tuple(instants(args.instants)))
    summary = run_study_file(study, args.out, args.jobs, args.scheduler, figures=args.figures, verbose=args.verbose)
    if args.json:
        print(json.dumps(summary, indent=2))
    print(f"wrote {summary['comparison']['csv']} and {summary['comparison']['json']}")
    failed = [c for c in summary["cases"] if "error" in c or len(c["converged"]) < len(c["instants"])]
    return 1 if failed else 0


def show_command(args: argparse.Namespace) -> int:
    from warpknee.studies.study_file import builtin_study_text

    print(builtin_study_text(args.name), end="")
    return 0


def run_muscle_command(args: argparse.Namespace) -> int:
    from warpknee.studies.muscle import run_muscle_study

    config = knee_configuration("muscle", args)
    changes = {"group": args.group, "max_force_N": args.max_force, "levels": args.levels, "held": args.held}
    if args.angles is not None:
        changes["angles_deg"] = _angles(args.angles, "muscle")
    try:
        config = config.with_values("muscle", **{k: v for k, v in changes.items() if v is not None})
    except ValueError as exc:
        raise SystemExit(f"warpknee study muscle: {exc}") from None
    out = Path(args.out or f"runs/muscle-{config['muscle'].group}-{args.model}")
    the_knee = configured_knee(config, args)
    summary = run_muscle_study(the_knee, out, config["muscle"], config["knee_run"], config_source=config.source)
    return _report(args, summary, f"{out / 'summary.json'}, {out / 'muscle.csv'} and {out / 'figures' / 'muscle.png'}")
