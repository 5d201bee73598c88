"""The knee commands of ``warpknee``: ``stance`` (the main job), ``mesh generate|inspect|export``
and ``study compression``."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

MODELS = ("simplified", "refined")
# how the knee's adduction and internal rotation are taken (warpknee.instant.options.ANGLE_CHOICES; kept
# here so that the parser does not import the FE stack)
ANGLE_CHOICES = ("prescribed", "passive", "free")
PRECISIONS = ("mixed", "double")  # warpknee.fe.linear.direct.PRECISIONS
CARRY = ("all", "first")  # warpknee.studies.levels.CARRY

SOLVER_HELP = "the direct solver's library (default auto: MKL's PARDISO on the refined knee, SuperLU on the simplified)"
PRECISION_HELP = ("PARDISO's factor: mixed (float32, each answer refined in float64; the default) or double "
                  "(SuperLU is always double)")  # fmt: skip


def add_commands(sub) -> None:
    st = sub.add_parser("stance", help="the main job: muscle forces and the knee's response through stance")
    st.add_argument("--cohort", default="normal", help="built-in cohort or a cohort file (docs/cohorts.md)")
    st.add_argument("--model", choices=MODELS, default="simplified")
    _dimension_option(st)
    st.add_argument("--mode", choices=("local", "global"), default="global")
    st.add_argument("--instants", default=None, help="comma-separated %% of stance (default 0,5,25,50,75,100)")
    st.add_argument("--device", default="cpu")
    st.add_argument("--adduction", choices=ANGLE_CHOICES, default="prescribed",
                    help="the knee adduction: the cohort's, prescribed (default); passive: this knee's own at "
                         "the instant's flexion and internal rotation, prescribed; free: not prescribed, the "
                         "knee balances the adduction moment and the angle is a result (docs/stance.md)")  # fmt: skip
    st.add_argument("--internal-rotation", choices=ANGLE_CHOICES, default="prescribed",
                    help="the knee internal rotation: the cohort's, prescribed (default); passive: this knee's "
                         "own at the instant's flexion (and adduction, unless that is passive or free too); "
                         "free: not prescribed, balanced by the knee")  # fmt: skip
    st.add_argument("--out-of-reach", choices=("release", "stop"), default="release",
                    help="an instant stopped because a held knee adduction or internal rotation leaves its "
                         "moment out of the muscles' reach: release (default), go on from its last state with "
                         "that rotation free, balanced by the knee (its record says so); stop: keep it stopped "
                         "(docs/stance.md)")  # fmt: skip
    st.add_argument("--mean-dilatation", type=_share, default=None, metavar="SHARE",
                    help="share of the hexahedra's bulk potential on their mean dilatation (default 0.9; "
                         "0: full integration, 1: pure mean dilatation)")  # fmt: skip
    st.add_argument("--solver", choices=("auto", "pardiso", "superlu"), default="auto", help=SOLVER_HELP)
    st.add_argument("--precision", choices=PRECISIONS, default="mixed", help=PRECISION_HELP)
    _path_rtol_option(st)
    st.add_argument("--out", default=None, help="output folder (default runs/stance-<cohort>-<mode>-<model>)")
    st.add_argument(
        "--resume",
        action="store_true",
        help="keep the instants a previous run finished, go on from the last muscle step of an unfinished one",
    )
    st.add_argument("--start-from", default=None, metavar="DIR",
                    help="start each instant from the final state a finished stance run of the same cohort and "
                         "options kept of it (DIR/instants/stance_PPP.state.npz), on another mesh of this knee: "
                         "the refined knee from the simplified one's solution (docs/stance.md)")  # fmt: skip
    st.add_argument("--jobs", type=_jobs, default="auto", metavar="N",
                    help="instants solved at once, each in its own process (default auto: one per core, no "
                         "more than the instants, memory allowing: the refined knee takes about 7 GB per "
                         "process; 1: in turn, in one process)")  # fmt: skip
    st.add_argument("--no-figures", action="store_true")
    st.add_argument("--verbose", action="store_true", help="a line for every FE solve (long runs: the refined knee)")
    st.add_argument("--json", action="store_true", help="print summary.json")
    st.set_defaults(func=_stance)
    m = sub.add_parser("mesh", help="the parametric knee's meshes: generate, inspect, export")
    msub = m.add_subparsers(dest="mesh_command", required=True)
    g = msub.add_parser("generate", help="write meshes/<model>.vtu and the parameters that made it")
    g.add_argument("model", nargs="?", choices=MODELS + ("all",), default="all")
    g.add_argument("--out", default="meshes", help="folder (default: meshes)")
    _dimension_option(g)
    g.set_defaults(func=_generate)
    i = msub.add_parser("inspect", help="counts, scaled Jacobians, watertightness, initial gaps, zones")
    i.add_argument("model", nargs="?", choices=MODELS, default="simplified")
    i.add_argument("--json", action="store_true")
    i.add_argument("--state", default=None, metavar="FIELDS.vtu",
                   help="also the clearance of unpaired surfaces in a solved state: a study's or instant's VTU "
                        "fields (its 'displacement' point field)")  # fmt: skip
    _dimension_option(i)
    i.set_defaults(func=_inspect)
    e = msub.add_parser("export", help="write the mesh in another format (by suffix: .inp, .msh, .vtu, ...)")
    e.add_argument("model", choices=MODELS)
    e.add_argument("path", help="output file")
    _dimension_option(e)
    e.set_defaults(func=_export)
    s = sub.add_parser("study", help="knee studies without muscles")
    s.add_argument("name", choices=("compression", "flexion"))
    s.add_argument("--model", choices=MODELS, default="simplified")
    _dimension_option(s)
    s.add_argument("--max-force", type=float, default=2000.0, help="N (compression)")
    s.add_argument("--levels", type=int, default=8, help="load levels (compression)")
    s.add_argument("--max-angle", type=float, default=90.0, help="degrees (flexion)")
    s.add_argument("--step", type=float, default=15.0, help="degrees between reported angles (flexion)")
    s.add_argument("--device", default="cpu")
    s.add_argument("--solver", choices=("auto", "pardiso", "superlu"), default="auto", help=SOLVER_HELP)
    s.add_argument("--precision", choices=PRECISIONS, default="mixed", help=PRECISION_HELP)
    _path_rtol_option(s)
    s.add_argument("--out", default=None, help="output folder (default: runs/<study>-<model>)")
    s.add_argument("--resume", action="store_true", help="go on from the last level an interrupted run finished")
    s.add_argument("--start-from", default=None, metavar="DIR",
                   help="start each level from the state the same study on another mesh (its --out DIR) kept "
                        "there: run the simplified study first, then the refined one from it")  # fmt: skip
    s.add_argument("--carry", choices=CARRY, default="all",
                   help="which levels start from --start-from's states: all (the default), or first (the prestrain "
                        "or 0 deg; the others along this knee's own path, which on the refined compression took no "
                        "longer than the carried-over starts, most of which failed)")  # fmt: skip
    s.add_argument("--other-dimensions", action="store_true",
                   help="let --start-from's states be of a knee of other dimensions (another --dimension, or a "
                        "built-in knee of an earlier version): they are only where each level's solves start, "
                        "and the dimensions that differ are kept in summary.json "
                        "(meta.start_from_other_dimensions)")  # fmt: skip
    s.add_argument("--json", action="store_true", help="print summary.json")
    s.add_argument("--verbose", action="store_true", help="a line for every FE solve (long runs: the refined knee)")
    s.set_defaults(func=_study)


def _stance(args: argparse.Namespace) -> int:
    from warpknee.fe.device import init_warp, resolve_device
    from warpknee.instant.options import DriverOptions
    from warpknee.knee.options import KneeRunOptions
    from warpknee.studies.stance import run_stance

    init_warp()
    instants = _instants(args.instants)
    cohort_tag = Path(args.cohort).stem
    out = Path(args.out or f"runs/stance-{cohort_tag}-{args.mode}-{args.model}")
    run = KneeRunOptions(device=resolve_device(args.device), direct_backend=args.solver,
                         direct_precision=args.precision)  # fmt: skip
    if args.mean_dilatation is not None:
        run = replace(run, mean_dilatation=args.mean_dilatation)
    if args.path_rtol is not None:
        run = replace(run, path_rtol=args.path_rtol or None)
    options = DriverOptions(mode=args.mode, run=run, adduction=args.adduction, internal_rotation=args.internal_rotation,
                            out_of_reach=args.out_of_reach)  # fmt: skip
    knee = _knee(args.model, args.dimension)
    summary = run_stance(knee, args.cohort, instants, out, options, resume=args.resume,
                         figures=not args.no_figures, verbose=args.verbose, jobs=args.jobs,
                         start_from=args.start_from)  # fmt: skip
    if args.json:
        print(json.dumps(summary, indent=2))
    failed = [i["stance_pct"] for i in summary["instants"] if not i["converged"]]
    print(f"wrote {out / 'summary.json'}, tables in {out / 'tables'}, fields in {out / 'fields'}"
          + (f", figures in {out / 'figures'}" if not args.no_figures else ""))  # fmt: skip
    if failed:
        print(f"not converged: {', '.join(f'{p:g}' for p in failed)} % (see their 'message' in summary.json)")
        return 1
    return 0


def _jobs(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of processes or 'auto', got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1 process, got {value}")
    return value


def _share(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {value:g}")
    return value


def _instants(text: str | None) -> list[float] | None:
    if not text:
        return None
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--instants {text!r}: expected comma-separated numbers, e.g. 0,25,50") from None


def _path_rtol_option(parser) -> None:
    parser.add_argument("--path-rtol", type=_share, default=None, metavar="TOL",
                        help="Newton tolerance of the increments before each step's last, relative to the "
                             "load (default 1e-3; the last increment converges to the full tolerance; 0: the "
                             "full tolerance throughout)")  # fmt: skip


def _dimension_option(parser) -> None:
    parser.add_argument("--dimension", action="append", type=_dimension, default=[], metavar="NAME=VALUE",
                        help="change one of the parametric knee's dimensions (mm or degrees; repeatable), "
                             "e.g. --dimension medial_slope_deg=5 (names: docs/knee.md)")  # fmt: skip


def _dimension(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` of ``--dimension``: a field of KneeDimensions (mm or degrees) and a number."""
    from dataclasses import fields

    from warpknee.geometry.knee.dimensions import KneeDimensions

    name, sep, value = text.partition("=")
    known = [f.name for f in fields(KneeDimensions)]
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    name = name.strip()
    if name not in known:
        raise argparse.ArgumentTypeError(f"unknown knee dimension {name!r}; known: {', '.join(known)}")
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"knee dimension {name}: expected a number, got {value!r}") from None
    return name, number


def _knee(model: str, dimensions: list[tuple[str, float]] | None = None):
    """The built-in knee at a resolution, with ``dimensions`` (name, value) changed."""
    from warpknee.geometry.knee.dimensions import KneeDimensions
    from warpknee.knee.model import Knee

    return Knee.parametric(model, replace(KneeDimensions(), **dict(dimensions or [])))


def _generate(args: argparse.Namespace) -> int:
    from warpknee.knee.inspect import write_mesh

    if args.dimension and Path(args.out) == Path("meshes"):
        # meshes/ holds the built-in knee's meshes, which the tests compare with the generator
        raise SystemExit("warpknee mesh generate: a knee with --dimension changes needs its own folder: --out DIR")
    for model in MODELS if args.model == "all" else (args.model,):
        knee = _knee(model, args.dimension)
        path = write_mesh(knee, Path(args.out) / f"{model}.vtu")
        print(f"{model}: {knee.mesh.n_elements:,} hexahedra, {knee.mesh.n_nodes:,} nodes -> {path}")
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from warpknee.fe.device import init_warp
    from warpknee.knee.inspect import inspect

    init_warp()
    knee = _knee(args.model, args.dimension)
    report = inspect(knee)
    if args.state:
        report["state"] = {"file": args.state, **_state_clearance(knee, Path(args.state))}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"{args.model}: {report['elements']:,} hexahedra, {report['nodes']:,} nodes; smallest scaled Jacobian "
          f"{report['min_scaled_jacobian']:.3f} ({report['non_positive_jacobians']} non-positive)")  # fmt: skip
    for name, p in report["parts"].items():
        zones = " / ".join(f"{100 * f:.1f}" for f in p.get("layer_fractions", []))
        th = p.get("thickness_mm", {})
        print(f"  {name:26s} {p['elements']:7,d} el.  min SJ {p['min_scaled_jacobian']:.3f}  open edges "
              f"{p['open_edges']}  thickness {th.get('mean', 0):.2f} mm ({th.get('min', 0):.2f} to "
              f"{th.get('max', 0):.2f}), thinnest layer {p.get('thinnest_layer_mm', 0):.2f} mm  "
              f"layers % {zones}")  # fmt: skip
    for name, c in report["contact"].items():
        if c["smallest_gap_mm"] is None:  # no node of either surface faces the other closely
            print(f"  contact {name:12s} surfaces apart (none within two element lengths)")
            continue
        print(f"  contact {name:12s} smallest gap {c['smallest_gap_mm']:+.3f} mm, "
              f"largest penetration {c['largest_penetration_mm']:.3f} mm")  # fmt: skip
    for name, d in report["unpaired_clearance"]["surfaces_mm"].items():
        print(f"  no pair: {name:58s} clearance {d:+.3f} mm")
    if args.state:
        print(f"in the state of {args.state}:")
        for name, d in report["state"]["unpaired_clearance"]["surfaces_mm"].items():
            print(f"  no pair: {name:58s} clearance {d:+.3f} mm")
    return 0


def _state_clearance(knee, path: Path) -> dict:
    """The unpaired clearance (geometry.clearance) of ``knee`` displaced by the 'displacement'
    point field of a VTU file of fields; a file that does not fit the knee is refused."""
    import meshio

    from warpknee.geometry.clearance import unpaired_clearance

    if not path.exists():
        raise SystemExit(f"{path}: no such file")
    fields = meshio.read(path)
    u = fields.point_data.get("displacement")
    if u is None:
        raise SystemExit(f"{path}: no point field 'displacement' (fields: {', '.join(fields.point_data) or 'none'})")
    if u.shape != knee.mesh.points.shape:
        raise SystemExit(f"{path}: field 'displacement' has shape {u.shape}, the {knee.name} knee has "
                         f"{knee.mesh.n_nodes} nodes")  # fmt: skip
    return {"unpaired_clearance": unpaired_clearance(knee.mesh, knee.mesh.points + u, knee.unpaired())}


def _export(args: argparse.Namespace) -> int:
    from warpknee.knee.inspect import write_mesh

    print(write_mesh(_knee(args.model, args.dimension), args.path))
    return 0


def _study(args: argparse.Namespace) -> int:
    from warpknee.fe.device import init_warp, resolve_device
    from warpknee.knee.options import KneeRunOptions
    from warpknee.studies.compression import run_compression
    from warpknee.studies.flexion import run_flexion

    init_warp()
    out = Path(args.out or f"runs/{args.name}-{args.model}")
    opts = KneeRunOptions(device=resolve_device(args.device), direct_backend=args.solver,
                          direct_precision=args.precision)  # fmt: skip
    if args.path_rtol is not None:
        opts = replace(opts, path_rtol=args.path_rtol or None)
    knee = _knee(args.model, args.dimension)
    if args.name == "flexion":
        summary = run_flexion(knee, out, args.max_angle, args.step, opts, resume=args.resume,
                              verbose=args.verbose, start_from=args.start_from, carry=args.carry,
                              other_dimensions=args.other_dimensions)  # fmt: skip
    else:
        summary = run_compression(knee, out, args.max_force, args.levels, opts, resume=args.resume,
                                  verbose=args.verbose, start_from=args.start_from, carry=args.carry,
                                  other_dimensions=args.other_dimensions)  # fmt: skip
    if args.json:
        print(json.dumps(summary, indent=2))
    print(f"wrote {out / 'summary.json'}, {out / 'levels.csv'} and figures in {out / 'figures'}")
    if not summary["meta"]["completed"]:
        print(f"stopped early: {summary['meta']['message']}")
    return 0 if summary["meta"]["completed"] else 1
