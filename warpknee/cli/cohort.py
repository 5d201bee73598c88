"""``warpknee cohort``: cohort files from users' gait data (docs/cohorts.md)."""

from __future__ import annotations

import argparse
from pathlib import Path


def _stance(text: str) -> tuple[float, float] | None:
    """``auto`` or ``START,END`` in seconds."""
    if text == "auto":
        return None
    try:
        start, end = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not 'auto' or START,END in seconds (e.g. 1.263,1.9415)"
        ) from None
    return start, end


def _coordinate(text: str) -> tuple[str, str]:
    angle, sep, name = text.partition("=")
    if not sep or not angle.strip() or not name.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not ANGLE=COORDINATE (e.g. knee_flexion=-knee_angle_r)")
    return angle.strip(), name.strip()


def add_parser(sub) -> None:
    c = sub.add_parser("cohort", help="cohort files from users' gait data (docs/cohorts.md)")
    csub = c.add_subparsers(dest="cohort_command", required=True)
    o = csub.add_parser(
        "from-opensim",
        help="a cohort from an OpenSim trial's inverse kinematics, inverse dynamics and ground reaction",
        description="Write a cohort file (docs/cohorts.md) from an OpenSim trial: each instant of the "
        "limb's stance, angles from the coordinates, external moments from inverse dynamics, the ground "
        "reaction in body weights in the pelvis frame.",
    )
    o.add_argument("--ik", required=True, metavar="FILE.mot", help="coordinates from inverse kinematics (or a .sto)")
    o.add_argument("--id", required=True, metavar="FILE.sto", help="inverse dynamics generalised forces (N m)")
    o.add_argument("--grf", required=True, metavar="FILE.mot", help="ground reaction forces (N, ground frame)")
    o.add_argument(
        "--external-loads",
        default=None,
        metavar="FILE.xml",
        help="the trial's ExternalLoads file: which force columns act on which foot (needed unless the "
        "columns are named ground_force_r_vx or the like)",
    )
    o.add_argument(
        "--knee-secondary",
        default=None,
        metavar="FILE.sto",
        help="a coordinates file whose knee adduction and internal rotation replace the IK's (e.g. COMAK's "
        "predicted *_values.sto)",
    )
    o.add_argument("--side", choices=("right", "left"), default="right", help="the limb (default right)")
    mass = o.add_mutually_exclusive_group(required=True)
    mass.add_argument("--mass", type=float, default=None, metavar="KG", help="the subject's mass (kg)")
    mass.add_argument("--model", default=None, metavar="FILE.osim", help="take the mass from this model's bodies")
    o.add_argument(
        "--stance",
        type=_stance,
        default=None,
        metavar="auto|START,END",
        help="stance in seconds, or auto (the default): found from the vertical force on the foot",
    )
    o.add_argument(
        "--threshold", type=float, default=20.0, metavar="N", help="vertical force of contact (default 20 N)"
    )
    o.add_argument("--every", type=float, default=5.0, metavar="PCT", help="%% of stance between instants (default 5)")
    o.add_argument(
        "--coordinate",
        action="append",
        type=_coordinate,
        default=[],
        metavar="ANGLE=[-]NAME",
        help="the coordinate of one cohort angle (hip_flexion, hip_adduction, hip_internal, knee_flexion, "
        "knee_adduction, knee_internal, ankle_dorsiflexion); -NAME when it counts the other way (repeatable)",
    )
    o.add_argument("--name", default=None, help="the cohort's name (default: the IK file's stem)")
    o.add_argument("--out", required=True, metavar="COHORT.csv", help="the cohort file to write")
    o.set_defaults(func=run_from_opensim)


def run_from_opensim(args: argparse.Namespace) -> int:
    from warpknee.gait.opensim_trial import cohort_from_opensim, model_mass_kg
    from warpknee.store.atomic import write_atomic

    mass = args.mass if args.mass is not None else model_mass_kg(args.model)
    cohort = cohort_from_opensim(
        args.ik,
        args.id,
        args.grf,
        mass_kg=mass,
        external_loads=args.external_loads,
        knee_secondary=args.knee_secondary,
        side=args.side,
        stance=args.stance,
        every=args.every,
        threshold_N=args.threshold,
        coordinates=dict(args.coordinate),
        name=args.name,
    )
    text = cohort.to_csv()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, lambda tmp: Path(tmp).write_text(text))
    first, last = min(cohort.instants), max(cohort.instants)
    print(f"wrote {out}: {len(cohort.instants)} instants, {first:g}-{last:g} % of stance, {cohort.side} limb")
    print(cohort.origin)
    return 0
