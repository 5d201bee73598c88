"""``warpknee study flexion``: the knee alone under passive flexion (METHOD section 7): the femur
fixed, the tibia's flexion prescribed from 0 to 90 degrees, its adduction and internal rotation
and all translations free, the patella free, ligaments prestrained first. A small axial load
(the prestrain's preload) keeps the joint closed and the quadriceps tone keeps the patella in
the trochlea; nothing else loads the knee."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

from warpknee.deck.options_table import options_as_toml_values
from warpknee.knee.model import Knee
from warpknee.knee.options import KneeRunOptions
from warpknee.knee.run import KneeRun
from warpknee.report.figures import curves
from warpknee.report.progress import live_progress, verbose_progress
from warpknee.report.tables import write_levels_csv
from warpknee.store.atomic import write_record_atomic
from warpknee.store.provenance import run_stamp
from warpknee.studies.levels import Level, elapsed_s, knee_changes, knee_run_record, progress_line, sweep


@dataclass
class FlexionPlan:
    """The flexion levels of ``warpknee study flexion`` (``[flexion]`` of a configuration)."""

    max_angle_deg: float = 90.0  # the deepest flexion
    step_deg: float = 15.0  # between reported angles
    rotation_step_deg: float = 1.0  # largest rotation per increment: larger ones let the femur slide over the menisci
    maps_at: tuple[float, ...] = (0.0, 45.0, 90.0)  # angles (deg) whose plateau pressure maps are drawn


# the knee's posterior condyles end there (condyle_posterior_arc_deg 110 from the distal point)
MAX_FLEXION_DEG = 120.0


def run_flexion(
    knee: Knee,
    out: str | Path,
    max_angle_deg: float = 90.0,
    step_deg: float = 15.0,
    options: KneeRunOptions | None = None,
    progress=print,
    rotation_step_deg: float = 1.0,
    maps_at: tuple[float, ...] = (0.0, 45.0, 90.0),
    resume: bool = False,
    verbose: bool = False,
    start_from: str | Path | None = None,
    start_from_levels: str = "all",
    other_dimensions: bool = False,
    config_source: str | None = None,
) -> dict:
    """Prestrain at full extension, then flex in levels of ``step_deg`` (degrees) up to
    ``max_angle_deg``, each reached in increments of at most ``rotation_step_deg`` (larger ones
    let the femur slide over the menisci and cut back). summary.json is written after every
    level; a level that does not converge ends the study with ``meta.message`` set and
    ``meta.completed`` false, keeping the levels before it. ``resume``: go on from the
    checkpoint an interrupted run of the same study left in ``out`` (``levels.sweep``). ``verbose``: a
    progress line for every FE solve too. ``start_from``: the output folder of this study on another
    mesh of the knee, whose state at each angle that level starts from (``levels.sweep``); ``start_from_levels``:
    "all" its angles, or only the "first" (0 degrees; the others along this knee's own path);
    ``other_dimensions``: let those states be of a knee of other dimensions, as starts.
    ``config_source``: the configuration file the options came from, recorded with them in
    ``meta.configuration``."""
    if not (math.isfinite(max_angle_deg) and 0.0 < max_angle_deg <= MAX_FLEXION_DEG):
        raise ValueError(
            f"flexion study: max_angle_deg must lie in (0, {MAX_FLEXION_DEG:g}] degrees, got {max_angle_deg!r}"
        )
    if not 0.0 < step_deg <= max_angle_deg:
        raise ValueError(f"flexion study: step_deg must lie in (0, max_angle_deg], got {step_deg} and {max_angle_deg}")
    out = Path(out)
    options = options or KneeRunOptions()
    t0 = time.perf_counter()
    run = KneeRun.start(knee, options, held_rotations=(0,))
    live_progress(run, progress)
    if verbose:
        verbose_progress(run, progress)
    axial = options.preload_N
    summary = {
        "meta": {
            "study": "flexion",
            "run": run_stamp(),
            "model": knee.name,
            "device": options.device,
            "elements": knee.mesh.n_elements,
            "nodes": knee.mesh.n_nodes,
            "max_angle_deg": max_angle_deg,
            "step_deg": step_deg,
            "axial_N": axial,
            "quadriceps_tone_N": options.quadriceps_tone_N,
            "stabilization": list(options.stabilization),
            "completed": False,
            "message": "",
        },
        "levels": [],
    }
    summary["meta"]["knee_fingerprint"] = knee.fingerprint()
    summary["meta"]["configuration"] = {
        "source": config_source,
        "flexion": options_as_toml_values(FlexionPlan(max_angle_deg, step_deg, rotation_step_deg, tuple(maps_at))),
        **knee_run_record(options, knee),
    }
    summary["meta"].update(knee_changes(knee))
    progress(f"flexion: {knee.name} knee, {knee.mesh.n_elements:,} elements; prestraining the ligaments")
    n_levels = int(math.floor(max_angle_deg / step_deg + 1e-9))
    angles = [0.0] + [step_deg * (k + 1) for k in range(n_levels)]
    if angles[-1] < max_angle_deg - 1e-9:
        angles.append(float(max_angle_deg))
    rot = run.layout.rotation_node("tibia")
    plan = [
        Level(
            angle,
            "prestrain" if k == 0 else f"{angle:.0f} deg",
            run.loads(axial_N=axial, flexion_deg=angle),
            4 if k == 0 else max(1, math.ceil((angle - angles[k - 1]) / rotation_step_deg)),
            f"{angle:.0f}deg",
            f"Tibial plateau pressure, {angle:.0f} deg flexion ({knee.name})",
            axial,
        )
        for k, angle in enumerate(angles)
    ]

    def flexion_moment(level: dict) -> None:
        # the moment the prescribed flexion needs: the knee's passive resistance (N m)
        level["flexion_moment_Nm"] = float(run.solver.last.residual[rot][0] * 1e-3)

    def describe(level: dict) -> str:
        pf = f"pf {level['contact']['pf']['force_N']:6.1f} N"
        if "patella" in level:  # a level from an older checkpoint may lack it
            pf += f", patella flexion {level['patella']['rotation_deg']['flexion']:5.1f} deg"
        return progress_line(f"{level['flexion_deg']:5.1f} deg", level, pf)

    start = None if start_from is None else Path(start_from)
    figures = sweep(
        run,
        plan,
        summary,
        "flexion_deg",
        "deg",
        out,
        progress,
        t0,
        describe,
        maps_at,
        flexion_moment,
        resume=resume,
        start_from=start,
        start_from_levels=start_from_levels,
        other_dimensions=other_dimensions,
    )
    if not summary["meta"]["completed"] and knee.spec is not None:
        note = trochlea_note(summary["levels"], knee.spec.dimensions.trochlea_from_deg)
        if note:
            summary["meta"]["message"] += "; " + note
    if summary["levels"]:
        title = f"Passive flexion ({knee.name})"
        figures["curves"] = str(
            curves(summary["levels"], "flexion_deg", "flexion (deg)", out / "figures" / "flexion.png", title)
        )
        write_levels_csv(out / "levels.csv", summary["levels"], "flexion_deg")
    summary["figures"] = figures
    summary["meta"]["wall_time_s"] = elapsed_s(summary, t0)
    write_record_atomic(out / "summary.json", summary)
    return summary


def trochlea_note(levels: list[dict], trochlea_from_deg: float) -> str:
    """A sentence for a flexion study that stopped with the patella near the distal end of its
    trochlea (its reference point within 15 degrees of it along the arc, at the last level
    reached): past there the patella's articular surface runs off the trochlea and no nearby
    equilibrium is left (docs/knee.md). Empty otherwise."""
    last = next((lv for lv in reversed(levels) if "patella" in lv), None)
    if last is None:
        return ""
    angle = last["patella"]["trochlear_angle_deg"]
    if angle > trochlea_from_deg + 15.0:
        return ""
    return (
        f"at {last['flexion_deg']:g} deg the patella's centre was at {angle:.1f} deg along its trochlea, "
        f"whose distal end is at {trochlea_from_deg:g} deg: it is running off the trochlea "
        "(docs/knee.md, passive flexion study)"
    )
