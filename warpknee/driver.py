"""The iteration at one instant of stance (METHOD section 6).

prestrain the ligaments -> rotate the tibia to the instant's JCS angles -> apply the distal
wrench -> repeat { solve the FE knee; read the unbalanced JCS moments M_u (the moments the
prescribed rotations need); if all are below the tolerance, stop; else take the knee moment
arms from the FE state, ask the static optimisation for muscle forces whose knee moments are
their current ones plus M_u, and apply them }. Every FE solve starts from the last state.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from warpknee.fe.newton import ConvergenceError
from warpknee.gait.cohort import Cohort, load_cohort
from warpknee.gait.wrench import DistalWrench, distal_wrench
from warpknee.knee import Knee
from warpknee.knee_muscles import QUADRICEPS, FEKneeLeverArms, KneeMuscle, knee_muscles
from warpknee.msk.muscles import muscle_table
from warpknee.msk.optimize import (
    InfeasibleDemandError,
    OptimizationOptions,
    build_moment_problem,
    solve_muscles,
)
from warpknee.studies.knee_state import KneeRun, KneeRunOptions, arrays_state, state_arrays
from warpknee.studies.results import instant_state
from warpknee.studies.warm_start import WarmStart, matching_meta

COMPONENTS = ("flexion", "adduction", "internal")


@dataclass
class DriverOptions:
    """Settings of the iteration; ``run`` holds the FE solver's."""

    mode: str = "global"
    tolerance_Nm: float = 0.1  # on every unbalanced JCS moment
    max_iterations: int = 20
    rotation_step_deg: float = 1.0  # largest rotation per FE increment: larger ones slide and cut back
    force_step_N: float = 250.0  # largest change of any applied force per FE increment
    optimizer: str = "slsqp"  # or "cvxpy"; where SLSQP does not converge, cvxpy solves the step
    # share of the optimiser's change in muscle forces applied per iteration. It starts at
    # ``relaxation`` and halves (down to ``min_relaxation``) whenever the largest unbalanced
    # moment grows: the knee's passive moments respond to the muscle forces, and at loaded
    # instants the undamped iteration overshoots and oscillates
    relaxation: float = 1.0
    min_relaxation: float = 0.25
    # and doubles again (up to ``relaxation``) after this many iterations in a row that lowered
    # it (0: never, the default). A share left at its floor makes the iteration crawl (each
    # iteration then removes only that share of what is left: the measured trial's 75 % went
    # 0.99, 0.79, 0.61, 0.46, ... down to 0.115 N m at the 20-iteration limit), but with
    # recovery after 2 the same instant went back to oscillating (0.31, 0.62, 0.50, 0.21, 0.37
    # N m) and its steps to cutbacks and traverses, so recovery stays an option
    relaxation_recovery: int = 0
    # and, after an iteration that lowered the unbalanced moments without turning them (their
    # vectors within ``steady_cosine`` of parallel), the share that would have removed them at
    # that rate: a step with share w that leaves the ratio r of the moments says the knee
    # answers with a gain of (1 - r) / w, so w / (1 - r) removes the rest (up to
    # ``relaxation``). The measured trial's 75 % crawled at r = 0.8 with w at its floor of 0.25
    # (0.99, 0.79, 0.61, ... 0.115 N m), its moments keeping their direction to a cosine of
    # 0.999; 0 or less: off
    steady_cosine: float = 0.95
    # the iteration's knee moment arms: every muscle's from the linearised FE knee (its
    # geometric arm plus the contacts' and ligaments' response); False: geometric arms for the
    # tibial muscles, as METHOD 5 has them (the reported muscle moments always use those)
    effective_lever_arms: bool = True
    # a muscle step that load control cannot finish keeps the equilibrium it reached, with that
    # share of the step's change in forces, if it got at least this far (the next iteration
    # goes on from there); below it, or for the other steps, the step is traversed
    least_step_share: float = 0.25
    # a step to the closest reachable demand is taken while the iteration still makes progress:
    # the instant stops with the InfeasibleDemandError once this many iterations in a row have
    # not brought the largest unbalanced moment below out_of_reach_progress times its smallest
    # value so far. The shortfall moves between the knee's equations as its state changes
    # (toe-off: adduction, then internal rotation), so comparing one step's shortfall with the
    # last one's stops live iterations; an iteration that creeps towards its closest reach
    # (toe-off: 0.936, 0.935 N m) makes no progress
    out_of_reach_patience: int = 2
    out_of_reach_progress: float = 0.9
    rotate_first: bool = False  # rotate the unloaded joint, then prestrain (the order is immaterial at equilibrium)
    # the knee adduction prescribed: "prescribed", the gait data's; "passive", this knee's own
    # at the instant's flexion and internal rotation (``passive_path_deg``). Gait data's
    # adduction is the subject's knee's, or another model's estimate of it (the cohorts'
    # COMAK angles): prescribed on this knee, a misfit of a few degrees lifts a compartment
    # off, and at 25 % of stance 2.2 deg of it put the knee out of the muscles' reach;
    # "free", not prescribed at all: the tibia's adduction is left free through the instant,
    # the knee's contacts and ligaments balance the adduction moment, the muscle problem drops
    # that knee equation, and the angle is a result
    adduction: str = "prescribed"
    # the knee internal rotation, likewise: "passive" takes this knee's own at the instant's
    # flexion (and adduction, where that is prescribed). At toe-off (38 deg of flexion) the
    # cohort's 3 deg lies about 7 deg external of this knee's path, and internal rotation
    # was out of the muscles' reach by 1.7 N m; "free" as for the adduction
    internal_rotation: str = "prescribed"
    # what a stance study does with an instant that stops because a prescribed knee rotation's
    # moment is out of the muscles' reach (the InfeasibleDemandError on the knee adduction or
    # internal rotation equation): "release", solve it on from its last state with that
    # rotation free, the knee balancing its moment (``released_options``; the record says so);
    # "stop", keep the stopped instant. The cohorts' angles are the subject's knee's, or
    # another model's estimate of it: on this knee they can lie off its passive path by more
    # than the muscles can pull back (normal cohort, 25 % and 100 % of stance: 4.5 and 1.3 N m
    # short at internal rotation), where the instant has no solution with the angle held
    out_of_reach: str = "release"
    # a warm start's carried-over state leaves the tissues out of equilibrium on this mesh (the
    # simplified knee's strains in the refined knee's materials: 7 to 10 kN on the tibia at 25
    # and 75 % of stance). Its first solve is posed at the instant's loads at once; where that
    # fails, the imbalance is added to the loads and shed over this many increments, which can
    # cut back (0: never). Shed from the start, the refined 75 % instant in local mode was
    # still in that solve after 22 minutes alone on the 2 cores; posed at once it took 20
    # Newton iterations (869 s, sharing the cores three ways)
    warm_release_increments: int = 4
    run: KneeRunOptions = field(default_factory=KneeRunOptions)
    optimization: OptimizationOptions = field(default_factory=OptimizationOptions)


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
    out_of_reach: str = ""  # the equation whose InfeasibleDemandError stopped the instant, if one did
    # the attempts before this one that stopped out of reach, each rotation then released
    # (``stopped_attempt``); their seconds count in ``wall_time_s``
    released: list[dict] = field(default_factory=list)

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
            "history": [{"iteration": h.iteration, "max_unbalanced_Nm": h.max_unbalanced_Nm,
                         "unbalanced_Nm": h.unbalanced_Nm, "muscle_groups_N": h.muscle_groups_N,
                         "newton_iterations": h.newton_iterations, "seconds": h.seconds,
                         **({"note": h.note} if h.note else {})} for h in self.history],
            "steps": self.steps,
            "wall_time_s": self.wall_time_s,
            # of which the linear solver's factorisations (or preconditioners), all steps
            "factor_seconds": sum(st.get("factor_seconds", 0.0) for st in self.steps)
            + sum(r["factor_seconds"] for r in self.released),
        }  # fmt: skip

    def stopped_attempt(self, rotation: str) -> dict:
        """What this attempt, stopped out of reach, leaves in the record of the instant that
        goes on with ``rotation`` ("adduction", "internal") released: the angle it held (deg),
        why it stopped, its muscle iterations' largest unbalanced moments (N m) and last muscle
        groups (N), Newton iterations and seconds (of which factorising)."""
        factor = sum(st.get("factor_seconds", 0.0) for st in self.steps) + sum(
            r["factor_seconds"] for r in self.released
        )
        return {"rotation": rotation, "held_deg": self.knee_angles_deg[COMPONENTS.index(rotation)],
                "equation": self.out_of_reach, "message": self.message, "iterations": self.iterations,
                "max_unbalanced_Nm": [h.max_unbalanced_Nm for h in self.history],
                "muscle_groups_N": self.history[-1].muscle_groups_N if self.history else {},
                "newton_iterations": sum(st.get("newton_iterations", 0) for st in self.steps),
                "wall_time_s": self.wall_time_s, "factor_seconds": factor}  # fmt: skip

    def after(self, stopped: list[dict]) -> InstantResult:
        """This result as the attempt after the ``stopped`` ones (``stopped_attempt``): their
        records kept, their seconds counted in its wall time."""
        wall = self.wall_time_s + sum(r["wall_time_s"] for r in stopped)
        return replace(self, released=list(stopped), wall_time_s=wall)


class InstantDriver:
    """One instant's FE knee, its loads and the muscle iteration."""

    def __init__(self, knee: Knee, cohort: Cohort, stance_pct: float, options: DriverOptions,
                 watch: Callable[[KneeRun], None] | None = None, passive_path: dict | None = None,
                 passive_start: dict | None = None) -> None:  # fmt: skip
        """``watch`` is called with every KneeRun the instant solves, as it is made (the passive
        path's, then the instant's own): to attach progress reports. ``passive_path``: the
        record of a passive path solved before for this instant (``checkpoint_passive_path``),
        whose angles are taken instead of solving it again (on the refined knee it takes an
        hour). ``passive_start``: the passive path's prestrained state from another instant of
        the same knee and options (its ``passive_prestrained``), adopted instead of solving it."""
        self.knee, self.cohort, self.options = knee, cohort, options
        instant = cohort.instant(stance_pct)
        self.passive_path: dict = {}
        self.passive_prestrained: dict | None = passive_start  # for the study's other instants
        free = passive_angles(options)
        # the rotations held (JCS columns) and the knee equations the muscles balance: a free
        # rotation balances its own moment
        self.held = held_rotations(options)
        self.equations = tuple(COMPONENTS[i] for i in self.held)
        if free and passive_path:
            missing = [f"{name}_deg" for name in free if f"{name}_deg" not in passive_path]
            if missing:
                raise ValueError(f"driver: the passive path given lacks {', '.join(missing)}")
            self.passive_path = dict(passive_path)
            angles = {name: float(passive_path[f"{name}_deg"]) for name in free}
        elif free:
            t0 = time.perf_counter()
            # the path frees the free angles too: they are not held at the cohort's
            angles, newton, self.passive_prestrained = passive_path_deg(
                knee, instant, options, free + free_angles(options), watch, start=passive_start
            )
            for name in free:
                self.passive_path[f"gait_{name}_deg"] = getattr(instant, _INSTANT_ANGLE[name])
                self.passive_path[f"{name}_deg"] = angles[name]
            self.passive_path.update(newton_iterations=newton, seconds=time.perf_counter() - t0)
        if free:
            instant = replace(instant, **{_INSTANT_ANGLE[name]: angles[name] for name in free})
        self.instant = instant
        self.pose = self.instant.pose
        self.wrench: DistalWrench = distal_wrench(self.instant, cohort.body_weight_N)
        self.muscles: list[KneeMuscle] = knee_muscles(knee, self.pose)
        self.run = KneeRun.start(knee, options.run, held_rotations=self.held, points=[m.point for m in self.muscles])
        if watch is not None:
            watch(self.run)
        lay = self.run.layout
        self._point_node = {m.name: lay.point_nodes[m.point] for m in self.muscles}
        self._t_tibia, self._r_tibia = lay.translation_node("tibia"), lay.rotation_node("tibia")
        self.angles_rad = np.radians(np.array(self.pose.knee, dtype=float))
        self.forces_N = {m.name: 0.0 for m in self.muscles}
        self.optimizer_fallbacks = 0  # muscle problems SLSQP left to cvxpy/Clarabel
        self.warm: WarmStart | None = None  # where ``solve`` started from, if not the reference state

    # -- loads ---------------------------------------------------------------------------------
    def loads(self, angles_rad: np.ndarray, distal: float, forces: dict[str, float], preload: float = 0.0):
        """Load state: tibial angles (rad, prescribed; those of free rotations are not used),
        ``distal`` times the distal wrench, the muscle forces (N), the quadriceps tone and an
        axial preload (N)."""
        run = self.run
        t = run.loads(axial_N=preload)
        t.displacement[self._r_tibia] = angles_rad
        t.force[self._t_tibia] += distal * self.wrench.force_N
        t.force[self._r_tibia] += distal * 1e3 * self.wrench.moment_Nm  # N mm, global vector
        for m in self.muscles:
            t.force[self._point_node[m.name]] += forces.get(m.name, 0.0) * m.direction
        return t

    def _solve(self, name: str, target, change_N: float, change_deg: float = 0.0, at_least: int = 1,
               least_share: float = 1.0, traverse_first: bool = False,
               balanced: tuple | None = None) -> tuple[int, float]:  # fmt: skip
        """Reach ``target`` in increments of at most ``force_step_N`` and ``rotation_step_deg``.
        Where load control cannot, the free bodies creep on with re-anchored springs, and the
        springs are then released (``KneeRun.reach_released``), so the tibia and patella are
        held by the knee alone when the moments are read. A 2 N/mm spring left stretched by
        the tibia's 5 mm of travel carries 10 N; at 25 % stance it moved the first unbalanced
        moment by 0.8 N m. Where load control fails past ``least_share`` of the way, that
        equilibrium is kept; with ``traverse_first`` the bodies creep from the start
        (``KneeRun.reach_released``, with ``balanced`` its fallback). Returns the solves made and
        the share of the step reached."""
        o = self.options
        n = max(at_least, math.ceil(change_N / o.force_step_N), math.ceil(change_deg / o.rotation_step_deg))
        solves, passes, share = self.run.reach_released(name, target, increments=n, least_share=least_share,
                                                        traverse_first=traverse_first, balanced=balanced)  # fmt: skip
        return solves + passes, share

    # -- the state's moments ------------------------------------------------------------------
    def unbalanced_Nm(self) -> np.ndarray:
        """JCS moments (N m) that the prescribed rotations supply to the tibia; about a free
        rotation, the FE solve's residual there (next to nothing at its equilibrium)."""
        return self.run.solver.last.residual[self._r_tibia] * 1e-3

    def knee_angles_rad(self) -> np.ndarray:
        """The tibia's JCS angles (rad) in the current state: the prescribed ones, and where a
        rotation is free, where the knee took it."""
        return np.array(self.run.solver.u[self._r_tibia], dtype=float)

    def _axes(self) -> np.ndarray:
        body = self.run.layout.rigid.bodies[self.run.layout.body_index("tibia")]
        return body.rotation_axes.axes(body.rotation_axes.rotation(self.knee_angles_rad(), degrees=False))

    def lever_arms_m(self, quadriceps_sensitivity: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Knee moment arms (m) at the current state. Tibial muscles: the moment of a unit force
        at the point's current position about the tibia's current reference point. Quadriceps:
        the change of the tibia's JCS moment per unit force, from the linearised FE knee
        (``quadriceps_sensitivity``, the patella's ``moment_sensitivity``, when already known)."""
        run, lay = self.run, self.run.layout
        u = run.solver.u
        axes = self._axes()
        centre = lay.rigid.x_ref[self._t_tibia] + u[self._t_tibia]
        arms = {}
        for m in self.muscles:
            if m.name in QUADRICEPS:
                continue
            node = self._point_node[m.name]
            x = lay.rigid.x_ref[node] + u[node]
            arms[m.name] = axes.T @ np.cross(x - centre, m.direction) * 1e-3
        node = self._point_node[QUADRICEPS[0]]
        quad = [m for m in self.muscles if m.name in QUADRICEPS]
        if quadriceps_sensitivity is None:
            quadriceps_sensitivity = self.moment_sensitivity(node)
        sens = quadriceps_sensitivity  # (3 JCS, 3 force components), mm
        for m in quad:
            arms[m.name] = sens @ m.direction * 1e-3
        return arms

    def iteration_lever_arms_m(self) -> dict[str, np.ndarray]:
        """The knee moment arms (m) the muscle iteration uses: the change of the tibia's JCS
        moments per unit force of each muscle, from the linearised FE knee. For the quadriceps
        these are ``lever_arms_m``'s. A tibial muscle's force acts on the tibia as the same force
        at its reference point plus its moment about it, so its arm is the geometric one plus
        the knee's response to a force at the reference point, which one linearisation per
        force component gives for all of them: how the contacts and ligaments shift their share
        of the moments as the muscles compress the joint. With geometric arms alone the
        iteration ignores that response, and at loaded instants it overshoots (METHOD's arms,
        kept with ``effective_lever_arms=False``)."""
        if not self.options.effective_lever_arms:
            return self.lever_arms_m()
        # one linearisation for the patella's and the tibia's responses
        quad_node = self._point_node[QUADRICEPS[0]]
        sens = self.moment_sensitivities([quad_node, self._t_tibia])
        arms = self.lever_arms_m(quadriceps_sensitivity=sens[quad_node])
        response = sens[self._t_tibia] * 1e-3  # (3 JCS, 3 force components), m
        for m in self.muscles:
            if m.name not in QUADRICEPS:
                arms[m.name] = arms[m.name] + response @ m.direction
        return arms

    def moment_sensitivity(self, node: int) -> np.ndarray:
        """d(JCS moment on the tibia)/d(force at ``node``) (mm), columns per force component:
        minus the change of the prescribed rotations' reactions, from the FE knee linearised at
        its current state (Newton-Krylov, so sliding contact is in it)."""
        return self.moment_sensitivities([node])[node]

    def moment_sensitivities(self, nodes: list[int]) -> dict[int, np.ndarray]:
        """``moment_sensitivity`` of several nodes from one linearisation of the knee."""
        solver = self.run.solver
        forces = []
        for node in nodes:
            for j in range(3):
                f = np.zeros_like(solver.u)
                f[node, j] = 1.0
                forces.append(f)
        responses = solver.linear_responses(solver.loads, forces)
        out = {}
        for i, node in enumerate(nodes):
            out[node] = np.stack([-responses[3 * i + j][1][self._r_tibia] for j in range(3)], axis=1)
        return out

    # -- the iteration ------------------------------------------------------------------------
    def optimise(self, arms: dict[str, np.ndarray], target_Nm: np.ndarray):
        """Muscle forces whose knee JCS moments equal ``target_Nm`` (and the hip and ankle
        equations of the mode)."""
        o = self.options
        ins = self.instant
        opt = replace(o.optimization, knee_extra_demand_Nm=tuple(target_Nm + np.array(ins.knee_moment)))
        prob = build_moment_problem(self.pose, ins.hip_moment, ins.knee_moment, ins.ankle_dorsiflexion_moment_Nm,
                                    o.mode, knee=FEKneeLeverArms(arms, self.equations), options=opt)  # fmt: skip
        sol = solve_muscles(prob, o.optimizer)
        if sol.method != o.optimizer:
            self.optimizer_fallbacks += 1
        return sol

    def optimise_closest(self, arms: dict[str, np.ndarray], target_Nm: np.ndarray):
        """``optimise``, or, where a knee equation's demand is out of the muscles' reach at this
        linearisation, the muscle forces for the closest demand they reach on it (each knee
        equation moved by its shortfall, one at a time). Returns the solution and the first
        InfeasibleDemandError met (None if the demand was feasible). Hip and ankle equations
        are the gait's own and are never moved."""
        target = np.array(target_Nm, dtype=float)
        first = None
        for _ in range(len(COMPONENTS) + 1):
            try:
                return self.optimise(arms, target), first
            except InfeasibleDemandError as exc:
                part = exc.equation.split()
                if part[0] != "knee" or part[-1] not in COMPONENTS:
                    raise
                first = first or exc
                target[COMPONENTS.index(part[-1])] -= exc.shortfall
        raise first

    def state(self) -> dict:
        """The solver's converged state: displacements, loads and contact multipliers."""
        return self.run.state()

    def adopt(self, state: dict) -> None:
        """Start from another driver's prestrained state of the same knee. The instants differ only
        in where unloaded muscle points sit, which are slaves of their bodies, so the state carries
        over exactly."""
        self.run.set_state(state)
        self.run.log.append({"step": "prestrain", "reused": True, "newton_iterations": 0, "seconds": 0.0})

    # -- checkpoints ---------------------------------------------------------------------------
    def _identity(self) -> dict:
        """What a checkpoint must match to be continued: the knee, the instant, the mode and the
        tolerance. Other options (the solvers') may differ: the instant then goes on under the
        new ones, and its history says so."""
        o = self.options
        return {"model": self.knee.name, "knee_fingerprint": self.knee.fingerprint(), "cohort": self.cohort.name,
                "stance_pct": self.instant.stance_pct, "mode": o.mode, "tolerance_Nm": o.tolerance_Nm,
                "adduction": o.adduction, "internal_rotation": o.internal_rotation,
                "dofs": int(self.run.solver.u.size),
                **({"warm_start": f"{self.warm.model} {self.warm.info['knee_fingerprint']}"}
                   if self.warm is not None else {})}  # fmt: skip

    def _save(self, path, it: _Iteration, elapsed_s: float) -> None:
        """Write the iteration's state to ``path`` (a checkpoint), if one is asked for."""
        if path is None:
            return
        from warpknee.report.checkpoint import write_checkpoint

        arrays = self.run.snapshot()
        if self.prestrained is not None:
            arrays.update(state_arrays("prestrained_", self.prestrained))
        info = {"identity": self._identity(), "options": repr(self.options), "iteration": it.as_dict(),
                "log": self.run.log,
                "forces_N": self.forces_N, "optimizer_fallbacks": self.optimizer_fallbacks,
                "elapsed_s": elapsed_s, "passive_path": self.passive_path}  # fmt: skip
        write_checkpoint(path, arrays, info)

    def _resume(self, path) -> tuple[_Iteration, float] | None:
        """Restore the state a checkpoint at ``path`` holds; None where there is none. A checkpoint
        of another knee, instant or options is an error that names the file and what differs."""
        from pathlib import Path

        from warpknee.report.checkpoint import identity_differences, read_checkpoint

        if path is None or not Path(path).exists():
            return None
        arrays, info = read_checkpoint(path)
        # both ways: a checkpoint of a warm-started instant is not the plain instant's
        differ = identity_differences(info["identity"], self._identity())
        if differ:
            raise ValueError(f"{path}: a checkpoint of another computation ({'; '.join(differ)}); "
                             "remove it to start this instant afresh")  # fmt: skip
        self.run.restore(arrays)
        if "prestrained_u" in arrays:
            self.prestrained = arrays_state("prestrained_", arrays, self.run.layout.problem)
        self.run.log[:] = info["log"]
        self.forces_N = {m.name: float(info["forces_N"].get(m.name, 0.0)) for m in self.muscles}
        self.optimizer_fallbacks = int(info["optimizer_fallbacks"])
        it = _Iteration.from_dict(info["iteration"])
        if info.get("options") != repr(self.options):
            part = "went on from a checkpoint written with other options"
            it.note = f"{it.note}; {part}" if it.note else part
        return it, float(info["elapsed_s"])

    def solve(self, progress=None, start: dict | None = None, checkpoint=None,
              warm: WarmStart | None = None) -> InstantResult:  # fmt: skip
        """The instant's iteration; ``start``: a prestrained state (``state()`` of another
        instant's driver after its prestrain) to begin from instead of solving it again.
        ``checkpoint``: a file (``.npz``) to which the state is written after the prestrain,
        the rotation, the distal loads and every muscle step; if it exists, the instant goes on
        from the state it holds, and the result is the uninterrupted one. ``warm``: the final
        state of this instant solved on another mesh of the knee (``studies.warm_start``): the
        prestrain, rotation and distal loads are replaced by one solve from that state, under
        the loads of its muscle forces, and the muscle iteration goes on from there."""
        o = self.options
        self.prestrained = None
        self.warm = warm
        t0 = time.perf_counter()
        say = progress or (lambda *_: None)
        zero = np.zeros(3)
        converged, message, out_of_reach = False, "", ""
        it = _Iteration(history=[], all_forces={}, relaxation=o.relaxation)
        try:
            resumed = self._resume(checkpoint)
            if resumed is not None:
                it, elapsed = resumed
                t0 -= elapsed
            phases = self._loading_phases(start) if warm is None else [self._warm_phase(warm)]
            for k, phase in enumerate(phases):
                if k < it.loaded:
                    continue
                applied = phase()
                if applied is not None:  # the muscle forces the phase loaded the knee with
                    it.all_forces = applied
                it.loaded, it.logged = k + 1, len(self.run.log)
                self._save(checkpoint, it, time.perf_counter() - t0)
            history, w = it.history, it.relaxation
            for k in range(it.next, o.max_iterations + 1):
                mu = self.unbalanced_Nm()
                # every solve of the muscle step: load control, a traverse, the springs' release
                newton = sum(s.get("newton_iterations", 0) for s in self.run.log[it.logged :])
                it.logged = len(self.run.log)
                history.append(IterationRecord(k, mu.tolist(), _groups(it.all_forces), newton,
                                               time.perf_counter() - t0, it.note))  # fmt: skip
                note = ""
                say(history[-1])
                if np.max(np.abs(mu)) < o.tolerance_Nm:
                    converged, message = True, f"converged in {k} muscle iterations"
                    break
                if k == o.max_iterations:
                    message = f"unbalanced moments still {np.max(np.abs(mu)):.3f} N m after {k} iterations"
                    break
                arms = self.iteration_lever_arms_m()
                current = sum((arms[n] * self.forces_N[n] for n in arms), zero)
                fallbacks = self.optimizer_fallbacks
                sol, short = self.optimise_closest(arms, current + mu)
                if self.optimizer_fallbacks > fallbacks:
                    note = "SLSQP did not converge; cvxpy/Clarabel solved the muscle problem"
                if short is not None:
                    # the linearised demand is out of reach: step to the closest the muscles
                    # come; the iteration converges only where the knee then balances
                    if _iterations_without_progress(history, o.out_of_reach_progress) >= o.out_of_reach_patience:
                        raise short
                    part = f"out of reach, stepped to the closest demand: {short}"
                    note = f"{note}; {part}" if note else part
                w = next_relaxation(history, w, o)
                # the forces applied: every muscle's (the hip's too, in global mode) moves the
                # share w of the way to the optimiser's; those on the knee load the FE model
                proposed = sol.as_dict()
                all_forces = it.all_forces
                names = set(all_forces) | set(proposed)
                step = {n: (1 - w) * all_forces.get(n, 0.0) + w * proposed.get(n, 0.0) for n in names}
                new = {m.name: step.get(m.name, 0.0) for m in self.muscles}
                change = max(abs(new[n] - self.forces_N[n]) for n in new)
                _, share = self._solve(f"muscles {k + 1}", self.loads(self.angles_rad, 1.0, new), change,
                                       least_share=o.least_step_share)  # fmt: skip
                if share < 1.0:
                    # loads are linear in the forces: the equilibrium reached holds this blend
                    step = {n: all_forces.get(n, 0.0) + share * (step[n] - all_forces.get(n, 0.0)) for n in names}
                    part = f"the FE solve reached {share:.0%} of the step's change in forces, kept"
                    note = f"{note}; {part}" if note else part
                it.all_forces, it.relaxation, it.note, it.next = step, w, note, k + 1
                self.forces_N = {m.name: step.get(m.name, 0.0) for m in self.muscles}
                self._save(checkpoint, it, time.perf_counter() - t0)
        except (ConvergenceError, InfeasibleDemandError, RuntimeError) as exc:
            message = f"{type(exc).__name__}: {exc}"
            out_of_reach = exc.equation if isinstance(exc, InfeasibleDemandError) else ""
        all_forces, history = it.all_forces, it.history
        state = instant_state(self) if self.run.solver.last is not None else {}
        wrench = {"force_N": self.wrench.force_N.tolist(), "moment_Nm": self.wrench.moment_Nm.tolist(),
                  "line_offset_mm": self.wrench.line_offset_mm}  # fmt: skip
        names = list(muscle_table()) if o.mode == "global" else sorted(set(all_forces) | set(self.forces_N))
        muscles = {n: float(all_forces.get(n, self.forces_N.get(n, 0.0))) for n in names}
        wall = time.perf_counter() - t0 + self.passive_path.get("seconds", 0.0)
        angles = [float(a) for a in self.pose.knee]
        if self.run.solver.last is not None:
            for i, a in enumerate(np.degrees(self.knee_angles_rad())):
                if i not in self.held:  # where the knee took its free rotations
                    angles[i] = float(a)
        return InstantResult(self.instant.stance_pct, self.cohort.name, o.mode, self.knee.name, converged, message,
                             history, muscles, state, wrench, list(self.run.log), wall, tuple(angles),
                             self.passive_path, out_of_reach)  # fmt: skip

    def _warm_phase(self, warm: WarmStart) -> Callable[[], dict[str, float]]:
        """The loading phase of an instant started from ``warm``: its state carried onto this
        knee (``WarmStart.state_on``), and the loads of its muscle forces solved from it, the
        bodies creeping from there to this knee's equilibrium on re-anchored springs
        (``_solve`` with ``traverse_first``): the first pass lets the deformation settle onto
        this mesh with the bodies held near their carried-over pose; where it fails, the
        tissues' imbalance is shed over ``warm_release_increments`` increments
        (``KneeRun.balancing_loads``). Started with the weak springs alone, Newton sat on the
        tibia's rotation on the refined knee (30 iterations, 872 and 1,009 s, at 75 % and 25 %
        of stance from the simplified knee's states) before the traverse took over. Returns
        every muscle's force."""

        def phase() -> dict[str, float]:
            forces = warm.muscles_N
            self.forces_N = {m.name: float(forces.get(m.name, 0.0)) for m in self.muscles}
            target = self.loads(self.angles_rad, 1.0, self.forces_N)
            balanced = warm.carry_onto(self.run, target, "warm start", self.options.warm_release_increments)
            self._solve("warm start", target, 0.0, traverse_first=True, balanced=balanced)
            return {k: float(v) for k, v in forces.items()}

        return phase

    def prestrain_state(self) -> dict | None:
        """Solve the ligament prestrain alone (METHOD 6 step 1) and return the state, for
        instants of the same knee to start from (``solve(start=...)``); None where the options
        rotate first (each instant then prestrains at its own pose)."""
        if self.options.rotate_first:
            return None
        self._loading_phases(None)[0]()
        return self.prestrained

    def _loading_phases(self, start: dict | None) -> list:
        """METHOD 6 steps 1 to 3 as three solves, in order: prestrain, rotate, apply the distal
        loads (no muscle forces); ``start``: a prestrained state to adopt instead of solving it."""
        o = self.options
        zero = np.zeros(3)
        preload = o.run.preload_N
        deg = float(np.degrees(np.abs(self.angles_rad[list(self.held)])).max())

        def rotate_unloaded() -> None:
            # the joint unloaded, the tibia follows its prescribed angles freely; then the
            # ligament prestrain and the preload close the joint at the instant's pose
            rot = self.loads(self.angles_rad, 0.0, {}, 0.0)
            rot.force[:] = 0.0
            rot.prestrain = 0.0
            self._solve("rotate", rot, 0.0, deg)

        def prestrain_rotated() -> None:
            self._solve("prestrain", self.loads(self.angles_rad, 0.0, {}, preload), 0.0, at_least=4)

        def prestrain() -> None:
            if start is not None:
                self.adopt(start)
            else:
                self._solve("prestrain", self.loads(zero, 0.0, {}, preload), 0.0, at_least=4)
            self.prestrained = self.state()

        def rotate() -> None:
            self._solve("rotate", self.loads(self.angles_rad, 0.0, {}, preload), 0.0, deg)

        def distal_loads() -> None:
            f = float(np.linalg.norm(self.wrench.force_N))
            self._solve("distal loads", self.loads(self.angles_rad, 1.0, {}), f + preload)

        if o.rotate_first:
            return [rotate_unloaded, prestrain_rotated, distal_loads]
        return [prestrain, rotate, distal_loads]


# the instant's field of each knee angle the driver may take from the knee's passive path
_INSTANT_ANGLE = {"adduction": "knee_adduction_deg", "internal": "knee_internal_deg"}


ANGLE_CHOICES = ("prescribed", "passive", "free")  # DriverOptions.adduction, .internal_rotation


def _angles_taken(options: DriverOptions, how_taken: str) -> tuple[str, ...]:
    """The knee angles ("adduction", "internal") whose option in ``options`` is ``how_taken``."""
    names = []
    for name, option in (("adduction", "adduction"), ("internal", "internal_rotation")):
        how = getattr(options, option)
        if how not in ANGLE_CHOICES:
            raise ValueError(f"driver: {option} must be one of {', '.join(ANGLE_CHOICES)}, got {how!r}")
        if how == how_taken:
            names.append(name)
    return tuple(names)


def passive_angles(options: DriverOptions) -> tuple[str, ...]:
    """The knee angles ("adduction", "internal") ``options`` take from the knee's passive path."""
    return _angles_taken(options, "passive")


def free_angles(options: DriverOptions) -> tuple[str, ...]:
    """The knee angles ("adduction", "internal") ``options`` leave free through the instant."""
    return _angles_taken(options, "free")


def held_rotations(options: DriverOptions) -> tuple[int, ...]:
    """The tibia's JCS rotations (columns of COMPONENTS) an instant holds: the flexion always,
    the others unless ``options`` leave them free."""
    free = free_angles(options)
    return tuple(i for i, name in enumerate(COMPONENTS) if name not in free)


OUT_OF_REACH_CHOICES = ("release", "stop")  # DriverOptions.out_of_reach
# the knee equation of each rotation an instant may release, and the option that holds it
_RELEASABLE = {"knee adduction": ("adduction", "adduction"), "knee internal": ("internal", "internal_rotation")}


def rotation_to_release(result: InstantResult, options: DriverOptions, released: tuple[str, ...] = ()) -> str | None:
    """The knee rotation ("adduction", "internal") whose moment stopped ``result`` out of the
    muscles' reach, where ``options`` hold it (prescribed, or at the passive path's angle) and
    release such rotations; None otherwise. After a rotation was released (``released``, by
    earlier attempts of the instant), the knee's flexion out of reach releases the rotation
    still held: the knee took its own angle for the released one, and the muscles cannot meet
    the flexion moment with the held one's moment met as well (on the knee with the 150 mm
    medial plateau, toe-off: 6.1 N m short in flexion once the internal rotation was free)."""
    if result.converged or options.out_of_reach != "release":
        return None
    if result.out_of_reach == "knee flexion" and released:
        held = [name for name, option in _RELEASABLE.values() if getattr(options, option) != "free"]
        return held[0] if len(held) == 1 else None
    if result.out_of_reach not in _RELEASABLE:
        return None
    name, option = _RELEASABLE[result.out_of_reach]
    return name if getattr(options, option) != "free" else None


def restart_from_reference(result: InstantResult) -> bool:
    """Whether an attempt started from a stopped attempt's state (a released rotation) failed
    in a way a start from the reference state may not: its FE solve found no equilibrium."""
    return not result.converged and result.message.startswith(("ConvergenceError", "RuntimeError"))


def released_options(options: DriverOptions, rotation: str) -> DriverOptions:
    """``options`` with the knee ``rotation`` ("adduction", "internal") left free."""
    option = {name: opt for name, opt in _RELEASABLE.values()}[rotation]
    return replace(options, **{option: "free"})


def prestrain_options(options: DriverOptions) -> DriverOptions:
    """Options for solving a study's shared prestrain: the passive path's angles are not needed
    for it (it is solved at the reference pose), but the rotations held must be the instants'."""
    return replace(
        options,
        adduction="prescribed" if options.adduction == "passive" else options.adduction,
        internal_rotation="prescribed" if options.internal_rotation == "passive" else options.internal_rotation,
    )


def passive_path_deg(knee: Knee, instant, options: DriverOptions, free: tuple[str, ...] = ("adduction",),
                     watch: Callable[[KneeRun], None] | None = None,
                     start: dict | None = None) -> tuple[dict[str, float], int, dict]:  # fmt: skip
    """The knee's own angles (deg) named in ``free`` ("adduction", "internal") at ``instant``'s
    flexion and its other angle, the Newton iterations it took and the path's prestrained
    state: those rotations and the tibia's translations free, the joint loaded only by the
    ligament prestrain, the axial preload and the quadriceps tone (the passive flexion study's
    loads), the stabilising springs released. The prestrain is solved with the held angles at
    zero, so its state is the same for every instant of a knee, its run options and ``free``:
    ``start`` adopts one solved before instead (on the refined knee it takes 11 minutes)."""
    o = options
    held = {0: instant.knee_flexion_deg}  # JCS column (COMPONENTS): angle (deg)
    for name, field_name in _INSTANT_ANGLE.items():
        if name not in free:
            held[COMPONENTS.index(name)] = getattr(instant, field_name)
    run = _prestrained_path(knee, o, free, watch, start)
    prestrained = run.snapshot()
    target = run.loads(axial_N=o.run.preload_N)
    r = run.layout.rotation_node("tibia")
    for i, deg in held.items():
        target.displacement[r, i] = math.radians(deg)
    largest = max(abs(d) for d in held.values())
    run.reach_released("passive path: rotate", target, increments=max(1, math.ceil(largest / o.rotation_step_deg)))
    newton = sum(e.get("newton_iterations", 0) for e in run.log)
    return {n: float(np.degrees(run.solver.u[r, COMPONENTS.index(n)])) for n in free}, newton, prestrained


def passive_path_prestrain(knee: Knee, options: DriverOptions, free: tuple[str, ...],
                           watch: Callable[[KneeRun], None] | None = None) -> dict:  # fmt: skip
    """The passive path's prestrained state (``passive_path_deg``'s third result) solved alone,
    for a study's instants to start their paths from: the same for all of them."""
    return _prestrained_path(knee, options, free, watch).snapshot()


def _prestrained_path(knee: Knee, options: DriverOptions, free: tuple[str, ...],
                      watch: Callable[[KneeRun], None] | None = None,
                      start: dict | None = None) -> KneeRun:  # fmt: skip
    """The passive path's FE knee (flexion held, and the angles not in ``free``), prestrained
    with its held angles at zero under the preload and quadriceps tone, or put in ``start`` (a
    ``KneeRun.snapshot``: with its stabilising springs' anchors, so that the rotation that
    follows starts as it does in place)."""
    bad = set(free) - set(_INSTANT_ANGLE)
    if bad or not free:
        raise ValueError(f"driver: the passive path frees adduction and/or internal rotation, got {free!r}")
    held = (0, *(COMPONENTS.index(name) for name in _INSTANT_ANGLE if name not in free))
    run = KneeRun.start(knee, options.run, held_rotations=tuple(sorted(held)))
    if watch is not None:
        watch(run)
    if start is not None:
        run.restore(start)
        run.log.append({"step": "passive path: prestrain", "reused": True, "newton_iterations": 0, "seconds": 0.0})
    else:
        run.reach_released("passive path: prestrain", run.loads(axial_N=options.run.preload_N), increments=4)
    return run


def checkpoint_passive_path(path, options: DriverOptions) -> dict | None:
    """The passive path an instant's checkpoint at ``path`` was solved on (``InstantDriver``'s
    ``passive_path``), or None where there is no checkpoint, it has none, or it took other
    angles from the knee than ``options`` do (resuming it then fails on its identity)."""
    from pathlib import Path

    from warpknee.report.checkpoint import read_checkpoint

    if path is None or not Path(path).exists():
        return None
    _, info = read_checkpoint(path)
    identity = info.get("identity", {})
    if (identity.get("adduction"), identity.get("internal_rotation")) != (options.adduction, options.internal_rotation):
        return None
    return info.get("passive_path") or None


@dataclass
class _Iteration:
    """Where the muscle iteration stands: what a checkpoint carries besides the FE state."""

    history: list[IterationRecord]
    all_forces: dict[str, float]  # N, every muscle's (the hip's too in global mode)
    relaxation: float
    note: str = ""  # how the step that led to the next record was taken
    next: int = 0  # the iteration to record next
    logged: int = 0  # FE steps logged when the last record was made
    loaded: int = 0  # loading phases done (prestrain, rotate, distal loads)

    def as_dict(self) -> dict:
        return {"history": [vars(h) for h in self.history], "all_forces": self.all_forces,
                "relaxation": self.relaxation, "note": self.note, "next": self.next, "logged": self.logged,
                "loaded": self.loaded}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> _Iteration:
        return cls([IterationRecord(**h) for h in d["history"]], dict(d["all_forces"]), float(d["relaxation"]),
                   d["note"], int(d["next"]), int(d["logged"]), int(d.get("loaded", 3)))  # fmt: skip


def next_relaxation(history: list[IterationRecord], w: float, options: DriverOptions) -> float:
    """The share of the optimiser's change to apply next: halved (to ``min_relaxation``) when
    the largest unbalanced moment grew in the last iteration; matched to the knee's gain when
    the last iteration lowered the moments steadily (``steady_cosine``): w / (1 - r) for the
    ratio r of their sizes, up to ``relaxation``; doubled (to ``relaxation``) after
    ``relaxation_recovery`` iterations in a row that lowered it; else ``w`` again."""
    moments = [h.max_unbalanced_Nm for h in history]
    if len(moments) >= 2 and moments[-1] > moments[-2]:
        return max(options.min_relaxation, 0.5 * w)
    if options.steady_cosine > 0.0 and len(history) >= 2 and w < options.relaxation:
        before, now = np.asarray(history[-2].unbalanced_Nm), np.asarray(history[-1].unbalanced_Nm)
        size_before, size_now = float(np.linalg.norm(before)), float(np.linalg.norm(now))
        if 0.0 < size_now < size_before:
            ratio = size_now / size_before
            if float(before @ now) >= options.steady_cosine * size_before * size_now:
                w = min(options.relaxation, w / (1.0 - ratio))
    n = options.relaxation_recovery
    if n > 0 and w < options.relaxation and len(moments) > n:
        if all(moments[-i] < moments[-i - 1] for i in range(1, n + 1)):
            return min(options.relaxation, 2.0 * w)
    return w


def _iterations_without_progress(history: list[IterationRecord], factor: float) -> int:
    """Iterations since the largest unbalanced moment last fell below ``factor`` times its
    smallest value before."""
    best, last = math.inf, 0
    for i, h in enumerate(history):
        if h.max_unbalanced_Nm < factor * best:
            best, last = h.max_unbalanced_Nm, i
    return len(history) - 1 - last


def _groups(forces: dict[str, float]) -> dict[str, float]:
    table = muscle_table()
    out: dict[str, float] = {}
    for n, f in forces.items():
        g = table[n].group
        out[g] = out.get(g, 0.0) + float(f)
    return out


def solve_instant(knee: Knee, cohort: str | Cohort = "normal", stance: float = 25.0, mode: str = "global",
                  options: DriverOptions | None = None, progress=None, start_from=None) -> InstantResult:  # fmt: skip
    """Muscle forces and the knee's passive response at one instant (METHOD section 6).
    ``start_from``: a final state a stance run kept of this instant on another mesh of the knee
    (``instants/stance_PPP.state.npz``, ``studies.warm_start``), to start from. A held rotation
    out of the muscles' reach is released as ``options.out_of_reach`` says (``solve_releasing``)."""
    cohort = load_cohort(cohort) if not isinstance(cohort, Cohort) else cohort
    options = replace(options or DriverOptions(), mode=mode)
    warm = None
    if start_from is not None:
        warm = WarmStart.read(start_from, matching_meta(cohort.name, options), float(stance), knee=knee)

    def attempt(o: DriverOptions, start: WarmStart | None, *_) -> tuple[InstantDriver, InstantResult]:
        driver = InstantDriver(knee, cohort, float(stance), o)
        return driver, driver.solve(progress, warm=start)

    result, _, _ = solve_releasing(attempt, options, warm)
    return result


ROTATION_WORDS = {"adduction": "adduction", "internal": "internal rotation"}


def solve_releasing(attempt: Callable, options: DriverOptions, start: WarmStart | None = None,
                    notify: Callable[[str], None] | None = None) -> tuple[InstantResult, object, object]:  # fmt: skip
    """An instant solved in attempts: ``attempt(options, warm, released, restarted)`` makes and
    solves one (an ``InstantDriver`` and its ``InstantResult``) from ``warm`` (None or
    ``start``: the instant's own start), ``released`` naming the rotations freed so far and
    ``restarted`` whether it is solved again from ``start``. Where an attempt stops with a held
    rotation out of the muscles' reach (``rotation_to_release``), the next goes on from its
    state with that rotation free; where that start finds no equilibrium, the released
    instant is solved again from ``start``, once. ``notify`` gets a line for each. Returns the
    last attempt's result with the stopped ones kept (``InstantResult.after``), the first
    attempt's driver and the last's."""
    if options.out_of_reach not in OUT_OF_REACH_CHOICES:  # before hours of work, not after
        raise ValueError(f"driver: out_of_reach must be one of {', '.join(OUT_OF_REACH_CHOICES)}, "
                         f"got {options.out_of_reach!r}")  # fmt: skip
    say = notify or (lambda _: None)
    stopped: list[dict] = []
    warm, first = start, None
    while True:
        freed = tuple(r["rotation"] for r in stopped if not r.get("restarted"))
        driver, result = attempt(options, warm, freed, bool(stopped) and stopped[-1].get("restarted", False))
        first = first or driver
        rotation = rotation_to_release(result, options, freed)
        if rotation is None and warm is not start and restart_from_reference(result):
            # the stopped state (its muscle forces stepped to the closest reach) led the released
            # knee nowhere (toe-off: 35 deg of internal rotation, then no equilibrium)
            last = stopped[-1]
            stopped.append(
                {**result.stopped_attempt(last["rotation"]), "held_deg": last["held_deg"], "restarted": True}
            )
            say(f"from the stopped state: {result.message}; solving it again from the reference state")
            warm = start
            continue
        if rotation is None:
            return result.after(stopped), first, driver
        # the angle held has no solution within the muscles' reach: go on from this state with
        # it free (the stopped attempt's record is kept in the instant's)
        stopped.append(result.stopped_attempt(rotation))
        say(f"{ROTATION_WORDS[rotation]} released ({result.out_of_reach} out of the muscles' reach at the "
            f"cohort's {stopped[-1]['held_deg']:.2f} deg); going on with it free")  # fmt: skip
        options = released_options(options, rotation)
        warm = WarmStart.of_run(driver.run, result.muscles_N, f"its state with the {rotation} held")
