"""``warpknee study muscle``: the knee alone under one muscle group's force (METHOD 7, the
gastrocnemius study's second part). At each flexion angle the ligaments are prestrained at full
extension, the knee is flexed passively to the angle (flexion prescribed, the other rotations
and the translations free, or the chosen rotations held at 0, the reference pose's), and the
group's force is raised from 0 to its largest in levels, split over its muscles by PCSA, each
along its line at that angle (``knee.muscles``). The prestrain needs the joint closed and the
patella seated: the 20 N axial preload and the 20 N quadriceps tone of the passive studies stay
on throughout; the group's force is the only load that changes. Each level reports the tibia's
motion from the unloaded state at that angle, the flexion moment the group puts on the knee
(the prescribed flexion's reaction, N m, positive flexing), its effective lever arm (moment
over force, mm), every ligament bundle's force and the contact per compartment."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from warpknee.deck.options_table import options_as_toml_values
from warpknee.knee.model import Knee
from warpknee.knee.muscles import knee_muscles
from warpknee.knee.options import KneeRunOptions
from warpknee.knee.run import KneeRun
from warpknee.msk.muscles import muscle_table
from warpknee.msk.skeleton import Pose
from warpknee.report.figures import muscle_study_chart
from warpknee.report.progress import live_progress
from warpknee.report.tables import write_csv_atomic
from warpknee.store.atomic import write_record_atomic
from warpknee.store.provenance import run_stamp
from warpknee.studies.levels import elapsed_s, knee_changes, knee_run_record

# the groups a study can load the knee with, and their muscles (METHOD 4.6)
GROUPS = {
    "gastrocnemius": ("GM", "GL"),
    "quadriceps": ("RF", "VIM", "VL", "VMO"),
    "hamstrings": ("BFLH", "BFSH", "SM", "ST"),
}
# the knee rotations a variant holds at 0 (JCS indices of the tibia: 1 adduction, 2 internal)
HELD = {"none": (), "adduction": (1,), "internal": (2,), "both": (1, 2)}


@dataclass
class MusclePlan:
    """The muscle study of ``warpknee study muscle`` (``[muscle]`` of a configuration)."""

    # the muscle group whose force loads the knee, split over its muscles by PCSA
    group: str = field(default="gastrocnemius", metadata={"choices": tuple(GROUPS)})
    max_force_N: float = 1000.0  # the group's largest force (N)
    levels: int = 4  # force levels from 0 to max_force_N
    angles_deg: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0)  # flexion angles (deg)
    # knee rotations held at 0 (the reference pose's): none, adduction (varus-valgus), internal
    # (internal-external rotation) or both
    held: str = field(default="none", metadata={"choices": tuple(HELD)})
    # the femoral origins (the gastrocnemius's) moved in the femur frame, mm: X anterior, Y
    # superior, Z lateral of a right knee
    origin_shift_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_step_deg: float = 1.0  # largest flexion increment between angles

    def __post_init__(self) -> None:
        if self.group not in GROUPS:
            raise ValueError(f"muscle study: group {self.group!r}: expected one of {', '.join(GROUPS)}")
        if self.held not in HELD:
            raise ValueError(f"muscle study: held {self.held!r}: expected one of {', '.join(HELD)}")
        angles = tuple(float(a) for a in self.angles_deg)
        if not angles or any(not 0.0 <= a <= 120.0 for a in angles) or list(angles) != sorted(set(angles)):
            raise ValueError(f"muscle study: angles_deg must rise from 0 to at most 120 degrees, got {self.angles_deg}")
        self.angles_deg = angles
        if not (math.isfinite(self.max_force_N) and self.max_force_N > 0):
            raise ValueError(f"muscle study: max_force_N must be positive, got {self.max_force_N!r}")
        if self.levels < 1:
            raise ValueError(f"muscle study: levels must be at least 1, got {self.levels!r}")
        shift = tuple(float(v) for v in self.origin_shift_mm)
        if len(shift) != 3 or not all(math.isfinite(v) and abs(v) <= 20.0 for v in shift):
            raise ValueError(
                f"muscle study: origin_shift_mm must be three values within 20 mm, got {self.origin_shift_mm}"
            )
        self.origin_shift_mm = shift
        if not self.rotation_step_deg > 0.0:
            raise ValueError(f"muscle study: rotation_step_deg must be positive, got {self.rotation_step_deg!r}")


def pcsa_shares(group: str) -> dict[str, float]:
    """Each muscle's share of its group's force: its PCSA over the group's."""
    table = muscle_table()
    pcsa = {m: table[m].pcsa_mm2 for m in GROUPS[group]}
    total = sum(pcsa.values())
    return {m: a / total for m, a in pcsa.items()}


def _angle_run(knee: Knee, plan: MusclePlan, options: KneeRunOptions, angle: float):
    """A KneeRun with the group's muscles placed on their lines at ``angle`` of flexion."""
    muscles = [
        m
        for m in knee_muscles(knee, Pose((0.0, 0.0, 0.0), (angle, 0.0, 0.0), 0.0), origin_shift_mm=plan.origin_shift_mm)
        if m.name in GROUPS[plan.group]
    ]
    run = KneeRun.start(knee, options, held_rotations=(0, *HELD[plan.held]), points=[m.point for m in muscles])
    nodes = {m.name: run.layout.point_nodes[m.point] for m in muscles}
    return run, muscles, nodes


def flexion_moment_Nm(run: KneeRun) -> float:
    """The moment (N m) the loads put on the knee about its flexion axis, positive flexing: the
    negated reaction of the prescribed flexion (a JCS moment, N mm)."""
    residual = run.solver.last.residual[run.layout.rotation_node("tibia")]
    return -1e-3 * float(residual[0])


def run_muscle_study(
    knee: Knee,
    out: str | Path,
    plan: MusclePlan | None = None,
    options: KneeRunOptions | None = None,
    progress=print,
    config_source: str | None = None,
) -> dict:
    """At each of ``plan.angles_deg``: prestrain, flex, then raise the group's force level by
    level. summary.json is written after every level (nothing computed is lost when a later one
    fails); an angle or a level not reached is recorded with its message and the study goes on
    with the next angle. Also writes ``muscle.csv`` and ``figures/muscle.png``."""
    plan = plan or MusclePlan()
    options = options or KneeRunOptions()
    out = Path(out)
    t0 = time.perf_counter()
    shares = pcsa_shares(plan.group)
    summary = {
        "meta": {
            "study": "muscle",
            "run": run_stamp(),
            "model": knee.name,
            "elements": knee.mesh.n_elements,
            "knee_fingerprint": knee.fingerprint(),
            "group": plan.group,
            "shares": shares,
            "completed": False,
            "message": "",
            "configuration": {
                "source": config_source,
                "muscle": options_as_toml_values(plan),
                **knee_run_record(options, knee),
            },
        },
        "angles": [],
    }
    summary["meta"].update(knee_changes(knee))
    held = f", {plan.held} held" if plan.held != "none" else ""
    progress(f"muscle: {plan.group} on the {knee.name} knee ({knee.mesh.n_elements:,} elements){held}")
    failures = []
    for angle in plan.angles_deg:
        entry = {"flexion_deg": angle, "levels": []}
        summary["angles"].append(entry)
        run, muscles, nodes = _angle_run(knee, plan, options, angle)
        live_progress(run, progress)
        preload = options.preload_N
        try:
            run.reach_released("prestrain", run.loads(axial_N=preload, flexion_deg=0.0), increments=4)
            if angle > 0.0:
                steps = max(1, math.ceil(angle / plan.rotation_step_deg))
                run.reach_released(f"{angle:g} deg", run.loads(axial_N=preload, flexion_deg=angle), increments=steps)
        except RuntimeError as exc:  # the FE solve's failures (ConvergenceError)
            entry["message"] = f"unloaded state at {angle:g} deg: {type(exc).__name__}: {exc}"
            failures.append(f"{angle:g} deg")
            write_record_atomic(out / "summary.json", summary)
            continue
        base = run.solver.loads.copy()
        unloaded = run.tibia()
        entry["unloaded"] = {
            "tibia": unloaded,
            "ligaments_N": run.ligaments(),
            "flexion_moment_Nm": flexion_moment_Nm(run),
        }
        for k in range(1, plan.levels + 1):
            force = plan.max_force_N * k / plan.levels
            target = base.copy()
            for m in muscles:
                target.force[nodes[m.name]] += shares[m.name] * force * m.direction
            started = time.perf_counter()
            try:
                run.reach_released(f"{angle:g} deg, {force:g} N", target, increments=1)
            except RuntimeError as exc:
                entry["levels"].append({"force_N": force, "reached": False, "message": f"{type(exc).__name__}: {exc}"})
                failures.append(f"{angle:g} deg {force:g} N")
                write_record_atomic(out / "summary.json", summary)
                break
            moment = flexion_moment_Nm(run) - entry["unloaded"]["flexion_moment_Nm"]
            tibia = run.tibia()
            level = {
                "force_N": force,
                "reached": True,
                "flexion_moment_Nm": moment,
                "lever_arm_mm": 1e3 * moment / force,
                "tibia_translation_mm": (np.subtract(tibia["translation_mm"], unloaded["translation_mm"])).tolist(),
                "tibia_rotation_deg": {
                    a: tibia["rotation_deg"][a] - unloaded["rotation_deg"][a] for a in ("adduction", "internal")
                },
                "ligaments_N": run.ligaments(),
                "contact": _contact(run),
                "seconds": time.perf_counter() - started,
            }
            entry["levels"].append(level)
            acl = level["ligaments_N"].get("ACL-am", 0.0) + level["ligaments_N"].get("ACL-pl", 0.0)
            progress(
                f"  {angle:5.1f} deg {force:7.1f} N: flexion moment {moment:6.2f} N m "
                f"(arm {level['lever_arm_mm']:5.1f} mm), ACL {acl:5.1f} N, "
                f"internal {level['tibia_rotation_deg']['internal']:+.2f} deg"
            )
            write_record_atomic(out / "summary.json", summary)
    summary["meta"]["completed"] = not failures
    summary["meta"]["message"] = ("not reached: " + ", ".join(failures)) if failures else ""
    summary["table"] = write_muscle_table(out / "muscle.csv", summary)
    if any(e["levels"] for e in summary["angles"]):
        title = f"{plan.group.capitalize()} on the {knee.name} knee{held}"
        summary["figures"] = {"muscle": str(muscle_study_chart(summary, out / "figures" / "muscle.png", title))}
    summary["meta"]["wall_time_s"] = elapsed_s(summary, t0)
    write_record_atomic(out / "summary.json", summary)
    return summary


def _contact(run: KneeRun) -> dict:
    c = run.contact()
    keys = ("force_N", "covered_N", "uncovered_N", "area_mm2", "peak_MPa")
    return {side: {k: c[side][k] for k in keys} for side in ("tf_medial", "tf_lateral", "pf")}


def write_muscle_table(path: Path, summary: dict) -> str:
    """One row per reached level: angle, force, moment, lever arm, ACL bundles, tibia motion, contact."""
    header = [
        "flexion_deg",
        "force_N",
        "flexion_moment_Nm",
        "lever_arm_mm",
        "ACL-am_N",
        "ACL-pl_N",
        "PCL-al_N",
        "PCL-pm_N",
        "tibia_x_mm",
        "tibia_y_mm",
        "tibia_z_mm",
        "adduction_deg",
        "internal_deg",
        "tf_medial_N",
        "tf_lateral_N",
        "pf_N",
    ]
    rows = []
    for entry in summary["angles"]:
        for lv in entry["levels"]:
            if not lv["reached"]:
                continue
            lig, t, c = lv["ligaments_N"], lv["tibia_translation_mm"], lv["contact"]
            rows.append(
                [entry["flexion_deg"], lv["force_N"], lv["flexion_moment_Nm"], lv["lever_arm_mm"]]
                + [lig.get(b, 0.0) for b in ("ACL-am", "ACL-pl", "PCL-al", "PCL-pm")]
                + list(t)
                + [lv["tibia_rotation_deg"]["adduction"], lv["tibia_rotation_deg"]["internal"]]
                + [c["tf_medial"]["force_N"], c["tf_lateral"]["force_N"], c["pf"]["force_N"]]
            )
    return write_csv_atomic(path, header, rows)
