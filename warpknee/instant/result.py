"""What an instant reports from its FE state: contact, ligaments, bodies, passive moments and
the peaks of cartilage strain and fibril strain (METHOD section 6)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from warpknee.instant.options import COMPONENTS
from warpknee.knee.model import CARTILAGE_PARTS, MENISCI

ZONES = ((0.15, "superficial"), (0.375, "transitional"), (1.0, "deep"))  # depth fraction from the surface


def zone_of(mid_depth: float) -> str:
    """Cartilage zone of an element layer whose mid-depth fraction (from the articular surface)
    is ``mid_depth`` (METHOD 4.4)."""
    return next(name for bound, name in ZONES if mid_depth <= bound)


def strain_peaks(driver) -> dict:
    """Largest maximum principal logarithmic strain (%) of the matrix per cartilage part and
    zone and per meniscus, and the largest fibril strain (%) per fibril family."""
    run = driver.run
    knee = run.knee
    prob = run.layout.problem
    prob.u.assign(run.solver.u)
    fields = prob.solid.fields(prob.u)
    eps = np.linalg.eigvalsh(fields.log_strain)[:, -1] * 100.0
    fractions = np.asarray(knee.spec.resolution.cartilage_fractions) if knee.spec else None
    out: dict = {"matrix_max_principal_strain_pct": {}, "fibril_strain_pct": {}}
    for part in CARTILAGE_PARTS:
        layers, _ = knee.layers[part]
        per_zone: dict[str, float] = {}
        n = layers.shape[0]
        fr = fractions if fractions is not None and len(fractions) == n + 1 else np.linspace(0.0, 1.0, n + 1)
        for k in range(n):
            z = zone_of(0.5 * (fr[k] + fr[k + 1]))
            per_zone[z] = max(per_zone.get(z, -np.inf), float(eps[layers[k]].max()))
        out["matrix_max_principal_strain_pct"][part] = per_zone
    for part in MENISCI:
        out["matrix_max_principal_strain_pct"][part] = {"all": float(eps[knee.mesh.element_sets[part]].max())}
    for fam in prob.families:
        report = getattr(fam, "report", None)
        if report is not None and fam not in (prob.springs, run.layout.stops, run.layout.ties):
            for name, r in report().items():
                out["fibril_strain_pct"][name] = r["max_fibril_strain_pct"]
    return out


def instant_state(driver) -> dict:
    """The JSON-ready state of a driven instant (summary schema of DESIGN.md)."""
    run = driver.run
    lay = run.layout
    u = run.solver.u
    mu = driver.unbalanced_Nm()
    ext = np.array(driver.instant.knee_moment, dtype=float)
    # the quadriceps' arms need the knee linearised at this state; where that fails (a state
    # the FE solve did not finish), the muscle and passive moments are not known and are left
    # out with the reason, not reported as if the muscles carried nothing
    arms, muscle, passive, arms_error = None, None, None, ""
    try:
        arms = driver.lever_arms_m()
        muscle = sum((arms[n] * driver.forces_N[n] for n in arms), np.zeros(3))
        if not np.all(np.isfinite(muscle)):
            raise ArithmeticError(f"the muscles' knee moment is not finite: {muscle.tolist()}")
        # what the passive structures carry of the internal moment the external one calls for
        # ("external minus muscle" with both as internal moments), JCS components, N m
        passive = -ext - muscle
    except (RuntimeError, ArithmeticError, np.linalg.LinAlgError) as exc:
        arms, muscle, arms_error = None, None, f"the knee moment arms at this state failed: {type(exc).__name__}: {exc}"

    def jcs(v) -> dict:
        return (
            dict(zip(("flexion", "adduction", "internal"), np.asarray(v).tolist(), strict=True))
            if v is not None
            else {}
        )

    return {
        "contact": run.contact(),
        "ligaments": run.ligaments(),
        "tibial_spines": run.tibial_spines(),
        "tibia_translation_mm": u[lay.translation_node("tibia")].tolist(),
        "tibia_rotation_deg": np.degrees(u[lay.rotation_node("tibia")]).tolist(),
        "patella": run.patella(),
        "unpaired_clearance": run.unpaired_clearance(),
        "passive_moment_Nm": jcs(passive),
        "muscle_moment_Nm": jcs(muscle),
        **({"passive_moment_error": arms_error} if arms_error else {}),
        "unbalanced_Nm": mu.tolist(),
        "lever_arms_mm": {n: (1e3 * a).tolist() for n, a in arms.items()} if arms else {},
        "stabilization": run.stabilization(),
        "peaks": strain_peaks(driver),
    }


@dataclass
class IterationRecord:
    iteration: int
    unbalanced_Nm: list[float]
    muscle_groups_N: dict[str, float]
    newton_iterations: int
    seconds: float
    note: str = ""  # how the muscle step that led here was taken, if not plainly

    @property
    def max_unbalanced_Nm(self) -> float:
        return float(np.max(np.abs(self.unbalanced_Nm)))


@dataclass
class InstantResult:
    """What one instant produced; ``summary()`` is the JSON form (DESIGN.md schema)."""

    stance_pct: float
    cohort: str
    mode: str
    model: str
    converged: bool
    message: str
    history: list[IterationRecord]
    muscles_N: dict[str, float]
    state: dict  # contact, ligaments, tibia, patella, peaks, passive moments (studies.results)
    wrench: dict
    steps: list[dict]
    wall_time_s: float
    knee_angles_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the JCS angles prescribed
    passive_path: dict = field(default_factory=dict)  # where the adduction came from the knee's own path
    # the equation out of the muscles' reach that stopped the instant: its InfeasibleDemandError,
    # or an FE failure in a muscle step stepped towards its closest demand
    out_of_reach: str = ""
    # the attempts before this one that stopped out of reach, each rotation then released
    # (``stopped_attempt``); their seconds count in ``wall_time_s``
    released: list[dict] = field(default_factory=list)
    # where this attempt's time went (``InstantDriver.timing_counters``): the FE problem's evaluations and
    # their seconds (of which contact), the linear solver's factorisations and solves
    timing: dict = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        return len(self.history)

    @property
    def max_unbalanced_Nm(self) -> float:
        return self.history[-1].max_unbalanced_Nm if self.history else math.inf

    def summary(self) -> dict:
        s = self.state
        last = self.history[-1] if self.history else None
        return {
            "stance_pct": self.stance_pct,
            "converged": self.converged,
            "message": self.message,
            "iterations": self.iterations,
            "max_unbalanced_Nm": self.max_unbalanced_Nm if self.history else None,
            "unbalanced_Nm": dict(zip(COMPONENTS, last.unbalanced_Nm, strict=True)) if last else None,
            "muscles": self.muscles_N,
            "ligaments": s.get("ligaments", {}),
            "tibial_spines": s.get("tibial_spines", {}),
            "contact": s.get("contact", {}),
            "passive_moment_Nm": s.get("passive_moment_Nm", {}),
            **({"passive_moment_error": s["passive_moment_error"]} if s.get("passive_moment_error") else {}),
            "tibia_translation_mm": s.get("tibia_translation_mm", []),
            "patella": s.get("patella", {}),
            "unpaired_clearance": s.get("unpaired_clearance", {}),
            "peaks": s.get("peaks", {}),
            "stabilization": s.get("stabilization", {}),
            "distal_wrench": self.wrench,
            "knee_angles_deg": dict(zip(COMPONENTS, self.knee_angles_deg, strict=True)),
            **({"passive_path": self.passive_path} if self.passive_path else {}),
            **({"out_of_reach": self.out_of_reach} if self.out_of_reach else {}),
            **({"released": self.released} if self.released else {}),
            "history": [
                {
                    "iteration": h.iteration,
                    "max_unbalanced_Nm": h.max_unbalanced_Nm,
                    "unbalanced_Nm": h.unbalanced_Nm,
                    "muscle_groups_N": h.muscle_groups_N,
                    "newton_iterations": h.newton_iterations,
                    "seconds": h.seconds,
                    **({"note": h.note} if h.note else {}),
                }
                for h in self.history
            ],
            "steps": self.steps,
            "wall_time_s": self.wall_time_s,
            # of which the linear solver's factorisations (or preconditioners), all steps
            "factor_seconds": sum(st.get("factor_seconds", 0.0) for st in self.steps)
            + sum(r["factor_seconds"] for r in self.released),
            "prestrain_seconds": self.prestrain_seconds(),
            "timing": self.timing_with_released(),
        }

    def timing_with_released(self) -> dict:
        """``timing`` with the stopped attempts' counters added in (each key summed)."""
        total = dict(self.timing)
        for r in self.released:
            for key, value in r.get("timing", {}).items():
                total[key] = total.get(key, 0) + value
        return total

    def stopped_attempt(self, rotation: str) -> dict:
        """What this attempt, stopped out of reach, leaves in the record of the instant that
        goes on with ``rotation`` ("adduction", "internal") released: the angle it held (deg),
        why it stopped, its muscle iterations' largest unbalanced moments (N m) and last muscle
        groups (N), Newton iterations and seconds (of which factorising)."""
        factor = sum(st.get("factor_seconds", 0.0) for st in self.steps) + sum(
            r["factor_seconds"] for r in self.released
        )
        return {
            "rotation": rotation,
            "held_deg": self.knee_angles_deg[COMPONENTS.index(rotation)],
            "equation": self.out_of_reach,
            "message": self.message,
            "iterations": self.iterations,
            "max_unbalanced_Nm": [h.max_unbalanced_Nm for h in self.history],
            "muscle_groups_N": self.history[-1].muscle_groups_N if self.history else {},
            "newton_iterations": sum(st.get("newton_iterations", 0) for st in self.steps),
            "wall_time_s": self.wall_time_s,
            "factor_seconds": factor,
            "prestrain_seconds": self.prestrain_seconds(),
            "timing": self.timing_with_released(),
        }

    def prestrain_seconds(self) -> float:
        """Of ``wall_time_s``, the ligaments' prestrain (solved by the first attempt, or shared)."""
        own = sum(st.get("seconds", 0.0) for st in self.steps if st["step"].startswith("prestrain"))
        return own + sum(r.get("prestrain_seconds", 0.0) for r in self.released)

    def after(self, stopped: list[dict]) -> InstantResult:
        """This result as the attempt after the ``stopped`` ones (``stopped_attempt``): their
        records kept, their seconds counted in its wall time."""
        wall = self.wall_time_s + sum(r["wall_time_s"] for r in stopped)
        return replace(self, released=list(stopped), wall_time_s=wall)
