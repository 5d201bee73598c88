"""``warpknee study laxity``: the knee's laxity tests (METHOD section 8). At each flexion angle
the knee is loaded, from its prestrained, passively flexed state with every degree of freedom
but flexion free, by an anterior and a posterior drawer force on the tibia (N, along the tibia's
own anterior axis), a varus and a valgus moment and an internal and an external rotation moment
(N m, the knee JCS moments conjugate to adduction and internal rotation). Each test reports the
tibia's motion from the unloaded state (mm along the force; degrees of the loaded JCS angle),
every ligament's force, and each structure's share of the restraint: its change of force (or
moment) against the load over the load applied, for the ligaments, the articular contact
(cartilage and menisci) and the tibial spines. At equilibrium the shares add up to 100 %; ``unbalanced_pct`` keeps
what they miss (the weak stabilising springs, the solver's tolerance)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warpknee.deck.options_table import options_as_toml_values
from warpknee.knee.measure import tibial_body_contact
from warpknee.knee.model import Knee
from warpknee.knee.options import KneeRunOptions
from warpknee.knee.run import KneeRun
from warpknee.model.jcs import KNEE_RIGHT
from warpknee.report.figures import laxity_chart
from warpknee.report.progress import live_progress
from warpknee.store.atomic import write_record_atomic
from warpknee.store.provenance import run_stamp
from warpknee.studies.levels import elapsed_s, knee_changes, knee_run_record

# the tests, each a load on the tibia: (name, kind, sign); kind "drawer" is a force along the
# tibia's anterior axis, "adduction" and "internal" a JCS moment
TESTS = (
    ("anterior drawer", "drawer", 1.0),
    ("posterior drawer", "drawer", -1.0),
    ("varus", "adduction", 1.0),
    ("valgus", "adduction", -1.0),
    ("internal rotation", "internal", 1.0),
    ("external rotation", "internal", -1.0),
)
# structures whose shares are reported: name -> the bundles of warpknee/data/ligaments.csv
STRUCTURES = {
    "ACL": ("ACL-am", "ACL-pl"),
    "PCL": ("PCL-al", "PCL-pm"),
    "MCL": ("MCL-superficial", "MCL-deep"),
    "LCL": ("LCL",),
    "patellar tendon": ("patellar-tendon",),
    "patellar retinacula": ("MPFL", "LPFL"),
}
JCS_INDEX = {"adduction": 1, "internal": 2}


@dataclass
class LaxityPlan:
    """The laxity tests of ``warpknee study laxity`` (``[laxity]`` of a configuration)."""

    angles_deg: tuple[float, ...] = (0.0, 30.0, 60.0, 90.0)  # flexion angles (deg) the knee is tested at
    drawer_N: float = 100.0  # the anterior and posterior drawer force (N)
    varus_valgus_Nm: float = 10.0  # the varus and valgus moment (N m)
    rotation_Nm: float = 5.0  # the internal and external rotation moment (N m)
    load_increments: int = 4  # increments each test's load is applied in
    rotation_step_deg: float = 1.0  # largest flexion increment between angles

    def __post_init__(self) -> None:
        angles = tuple(float(a) for a in self.angles_deg)
        if not angles or any(not 0.0 <= a <= 120.0 for a in angles) or list(angles) != sorted(set(angles)):
            raise ValueError(f"laxity study: angles_deg must rise from 0 to at most 120 degrees, got {self.angles_deg}")
        self.angles_deg = angles
        for name in ("drawer_N", "varus_valgus_Nm", "rotation_Nm", "rotation_step_deg"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"laxity study: {name} must be positive, got {getattr(self, name)!r}")
        if self.load_increments < 1:
            raise ValueError(f"laxity study: load_increments must be at least 1, got {self.load_increments!r}")


def tibia_frame(run: KneeRun) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tibia's rotation (femur frame), its reference point's position (mm) and its JCS
    angles (radians) in ``run``'s current state."""
    rigid, u = run.layout.rigid, run.solver.u
    b = rigid.index["tibia"]
    angles = u[rigid.r_node(b)].copy()
    rot = rigid.bodies[b].rotation_axes.rotation(angles, degrees=False)
    return rot, rigid.centres[b] + u[rigid.t_node(b)], angles


def restraints(run: KneeRun) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """What holds the tibia, with its cartilage and menisci as one free body: per ligament
    bundle, the force (N) its strands put on the tibia and their moment (N mm) about the
    tibia's reference point, and the same for the articular contact ("articular contact": every
    contact pair with one surface on that body and the other off it, the femur and patella on
    plateaus and menisci) and for the tibial spines' stops ("tibial spines", the notch walls'
    push), all in the femur frame."""
    prob, lay = run.layout.problem, run.layout
    springs, rigid = prob.springs, lay.rigid
    tib = rigid.index["tibia"]
    _, centre, _ = tibia_frame(run)
    u = run.solver.u
    fe = springs.fe.numpy()
    x = rigid.x_ref[springs.ends] + u[springs.ends]
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for i, bundle in enumerate(springs.bundles):
        force, moment = np.zeros(3), np.zeros(3)
        for s in np.flatnonzero(springs.owner == i):
            for end in (0, 1):
                if rigid.slave_of[springs.ends[s, end]] == tib:
                    f = -fe[s, end]  # the strand's pull on its tibial end
                    force += f
                    moment += np.cross(x[s, end] - centre, f)
        out[bundle.name] = (force, moment)
    force, moment = np.zeros(3), np.zeros(3)
    for nodes, f in tibial_body_contact(lay):
        force += f.sum(axis=0)
        moment += np.cross(rigid.x_ref[nodes] + u[nodes] - centre, f).sum(axis=0)
    out["articular contact"] = (force, moment)
    stops = lay.stops
    if stops is not None:  # the notch walls' push on the tibial spines (bone on bone)
        push = stops.forces()
        at = rigid.x_ref[stops.conn[:, 0]] + u[stops.conn[:, 0]]
        out["tibial spines"] = (push.sum(axis=0), np.cross(at - centre, push).sum(axis=0))
    return out


def _test_load(run: KneeRun, base, kind: str, sign: float, plan: LaxityPlan):
    """The unloaded state's loads plus one test's load on the tibia, and the direction (for a
    drawer, the tibia's anterior axis in the femur frame) the test is read along."""
    lay = run.layout
    target = base.copy()
    rot, _, angles = tibia_frame(run)
    if kind == "drawer":
        direction = rot[:, 0]  # the tibia's anterior axis
        target.force[lay.translation_node("tibia")] += sign * plan.drawer_N * direction
        return target, direction
    size = plan.varus_valgus_Nm if kind == "adduction" else plan.rotation_Nm
    components = np.zeros(3)
    components[JCS_INDEX[kind]] = sign * size * 1e3  # N mm
    jcs_rot = KNEE_RIGHT.rotation(angles, degrees=False)
    target.force[lay.rotation_node("tibia")] += KNEE_RIGHT.vector_from_moments(components, jcs_rot)
    return target, None


def _shares(run: KneeRun, before: dict, kind: str, sign: float, direction, applied: float) -> dict[str, float]:
    """Each structure's share of the restraint (%): its change of force along the load (or of
    JCS moment) against it, over the load."""
    after = restraints(run)
    _, _, angles = tibia_frame(run)
    jcs_rot = KNEE_RIGHT.rotation(angles, degrees=False)

    def against(name: str) -> float:
        (f0, m0), (f1, m1) = before[name], after[name]
        if kind == "drawer":
            return -sign * float((f1 - f0) @ direction)
        k = JCS_INDEX[kind]
        return -sign * float(KNEE_RIGHT.moments_from_vector(m1 - m0, jcs_rot)[k]) * 1e-3  # N m

    shares = {s: 100.0 * sum(against(b) for b in bundles if b in after) / applied for s, bundles in STRUCTURES.items()}
    shares["articular contact"] = 100.0 * against("articular contact") / applied
    if "tibial spines" in after:
        shares["tibial spines"] = 100.0 * against("tibial spines") / applied
    return shares


def run_laxity(
    knee: Knee,
    out: str | Path,
    plan: LaxityPlan | None = None,
    options: KneeRunOptions | None = None,
    progress=print,
    config_source: str | None = None,
) -> dict:
    """Prestrain at full extension, flex to each of ``plan.angles_deg`` in turn, and there run
    the six laxity tests, each from the unloaded state at that angle. summary.json is written
    after every test (nothing computed is lost when a later one fails); a test whose load is
    not reached is recorded as such and the study goes on with the next."""
    plan = plan or LaxityPlan()
    options = options or KneeRunOptions()
    out = Path(out)
    t0 = time.perf_counter()
    run = KneeRun.start(knee, options, held_rotations=(0,))
    live_progress(run, progress)
    summary = {
        "meta": {
            "study": "laxity",
            "run": run_stamp(),
            "model": knee.name,
            "elements": knee.mesh.n_elements,
            "knee_fingerprint": knee.fingerprint(),
            "completed": False,
            "message": "",
            "configuration": {
                "source": config_source,
                "laxity": options_as_toml_values(plan),
                **knee_run_record(options, knee),
            },
        },
        "angles": [],
    }
    summary["meta"].update(knee_changes(knee))
    progress(f"laxity: {knee.name} knee, {knee.mesh.n_elements:,} elements; prestraining the ligaments")
    preload = options.preload_N
    run.reach_released("prestrain", run.loads(axial_N=preload, flexion_deg=0.0), increments=4)
    previous = 0.0
    failures = []
    for angle in plan.angles_deg:
        if angle > previous:
            steps = max(1, math.ceil((angle - previous) / plan.rotation_step_deg))
            try:
                run.reach_released(f"{angle:.0f} deg", run.loads(axial_N=preload, flexion_deg=angle), increments=steps)
            # the FE solve's failures (ConvergenceError): the angles beyond are out of reach
            except RuntimeError as exc:
                summary["meta"]["message"] = f"flexion to {angle:g} deg: {type(exc).__name__}: {exc}"
                break
        previous = angle
        base = run.solver.loads.copy()
        snapshot = run.snapshot()
        _, centre, angles = tibia_frame(run)
        before = restraints(run)
        entry = {
            "flexion_deg": angle,
            "unloaded": {"tibia": run.tibia(), "ligaments_N": run.ligaments()},
            "tests": [],
        }
        summary["angles"].append(entry)
        for name, kind, sign in TESTS:
            run.restore(snapshot)
            target, direction = _test_load(run, base, kind, sign, plan)
            applied = (
                plan.drawer_N
                if kind == "drawer"
                else (plan.varus_valgus_Nm if kind == "adduction" else plan.rotation_Nm)
            )
            record = {"test": name, "load": applied, "unit": "N" if kind == "drawer" else "N m"}
            started = time.perf_counter()
            try:
                run.reach_released(f"{angle:.0f} deg {name}", target, increments=plan.load_increments)
            except RuntimeError as exc:  # the FE solve's failures (ConvergenceError)
                record.update(reached=False, message=f"{type(exc).__name__}: {exc}")
                failures.append(f"{angle:g} deg {name}")
            else:
                _, centre1, angles1 = tibia_frame(run)
                if kind == "drawer":
                    motion, unit = float((centre1 - centre) @ direction) * sign, "mm"
                else:
                    motion, unit = float(np.degrees(angles1[JCS_INDEX[kind]] - angles[JCS_INDEX[kind]])) * sign, "deg"
                record.update(
                    reached=True,
                    motion=motion,
                    motion_unit=unit,
                    ligaments_N=run.ligaments(),
                    shares_pct=(shares := _shares(run, before, kind, sign, direction, applied)),
                    unbalanced_pct=100.0 - sum(shares.values()),
                    tibia=run.tibia(),
                )
                progress(
                    f"  {angle:5.1f} deg {name:18s} {motion:7.2f} {unit}; "
                    + ", ".join(f"{s} {v:4.0f} %" for s, v in record["shares_pct"].items() if abs(v) >= 5.0)
                )
            record["seconds"] = time.perf_counter() - started
            entry["tests"].append(record)
            write_record_atomic(out / "summary.json", summary)
        run.restore(snapshot)
    reached_all = len(summary["angles"]) == len(plan.angles_deg) and not failures
    summary["meta"]["completed"] = reached_all
    if failures:
        summary["meta"]["message"] = (summary["meta"]["message"] + "; " if summary["meta"]["message"] else "") + (
            "loads not reached: " + ", ".join(failures)
        )
    if summary["angles"]:
        summary["figures"] = {
            "laxity": str(laxity_chart(summary, out / "figures" / "laxity.png", f"Laxity ({knee.name} knee)"))
        }
    summary["meta"]["wall_time_s"] = elapsed_s(summary, t0)
    write_record_atomic(out / "summary.json", summary)
    return summary
