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
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from warpknee.fe.newton import ConvergenceError
from warpknee.gait.cohort import Cohort, load_cohort
from warpknee.gait.wrench import DistalWrench, distal_wrench
from warpknee.instant.options import (
    COMPONENTS,
    INSTANT_ANGLE_FIELDS,
    DriverOptions,
    free_angles,
    held_rotations,
    passive_angles,
)
from warpknee.instant.passive_path import passive_path_deg
from warpknee.instant.release import solve_releasing
from warpknee.instant.result import InstantResult, IterationRecord, instant_state
from warpknee.knee.model import Knee
from warpknee.knee.muscles import QUADRICEPS, FEKneeLeverArms, KneeMuscle, knee_muscles
from warpknee.knee.run import KneeRun
from warpknee.knee.transfer import StartState, matching_meta
from warpknee.msk.muscles import muscle_table
from warpknee.msk.optimize import (
    InfeasibleDemandError,
    build_moment_problem,
    solve_muscles,
)
from warpknee.store.checkpoint import identity_differences, read_checkpoint, write_checkpoint
from warpknee.store.state import arrays_state, state_arrays

# a muscle step that load control cannot finish keeps the equilibrium it reached if it got this
# share of the way (the next iteration goes on from there); below it the step is traversed
LEAST_STEP_SHARE = 0.25
# a step to the closest reachable demand counts as progress while it brings the largest
# unbalanced moment below this share of its smallest value so far
OUT_OF_REACH_PROGRESS = 0.9
# a start from another mesh's state leaves the tissues out of equilibrium there: where its first
# solve, posed at once, fails, the imbalance is added to the loads and shed over this many increments
START_IMBALANCE_INCREMENTS = 4


class InstantDriver:
    """One instant's FE knee, its loads and the muscle iteration."""

    def __init__(
        self,
        knee: Knee,
        cohort: Cohort,
        stance_pct: float,
        options: DriverOptions,
        on_run: Callable[[KneeRun], None] | None = None,
        passive_path: dict | None = None,
        passive_start: dict | None = None,
    ) -> None:
        """``on_run`` is called with every KneeRun the instant solves, as it is made (the passive
        path's, then the instant's own): to attach progress reports. ``passive_path``: the
        record of a passive path solved before for this instant (``checkpoint_passive_path``),
        whose angles are taken instead of solving it again (on the refined knee it is
        costly). ``passive_start``: the passive path's prestrained state from another instant of
        the same knee and options (its ``passive_prestrained``), adopted instead of solving it."""
        if knee.side != cohort.side:
            raise ValueError(
                f"cohort {cohort.name} is of the {cohort.side} limb and the knee the {knee.side} one: "
                f"solve it on knee.for_side({cohort.side!r})"
            )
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
                knee, instant, options, free + free_angles(options), on_run, start=passive_start
            )
            for name in free:
                self.passive_path[f"gait_{name}_deg"] = getattr(instant, INSTANT_ANGLE_FIELDS[name])
                self.passive_path[f"{name}_deg"] = angles[name]
            self.passive_path.update(newton_iterations=newton, seconds=time.perf_counter() - t0)
        if free:
            instant = replace(instant, **{INSTANT_ANGLE_FIELDS[name]: angles[name] for name in free})
        self.instant = instant
        self.pose = self.instant.pose
        self.wrench: DistalWrench = distal_wrench(self.instant, cohort.body_weight_N)
        if knee.side == "left":  # the cohort's anatomical values, in the mirror-image knee's frame
            self.wrench = self.wrench.mirrored()
        self.muscles: list[KneeMuscle] = knee_muscles(knee, self.pose)
        self.run = KneeRun.start(knee, options.run, held_rotations=self.held, points=[m.point for m in self.muscles])
        if on_run is not None:
            on_run(self.run)
        lay = self.run.layout
        self._point_node = {m.name: lay.point_nodes[m.point] for m in self.muscles}
        self._t_tibia, self._r_tibia = lay.translation_node("tibia"), lay.rotation_node("tibia")
        self.angles_rad = np.radians(np.array(self.pose.knee, dtype=float))
        self.forces_N = {m.name: 0.0 for m in self.muscles}
        self.optimizer_fallbacks = 0  # muscle problems SLSQP left to cvxpy/Clarabel
        self.start_state: StartState | None = None  # where ``solve`` started from, if not the reference state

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

    def _solve(
        self,
        name: str,
        target,
        change_N: float,
        change_deg: float = 0.0,
        at_least: int = 1,
        least_share: float = 1.0,
        traverse_first: bool = False,
        balanced: tuple | None = None,
    ) -> tuple[int, float]:
        """Reach ``target`` in increments of at most ``force_step_N`` and ``rotation_step_deg``.
        Where load control cannot, the free bodies creep on with re-anchored springs, and the
        springs are then released (``KneeRun.reach_released``), so the tibia and patella are held by
        the knee alone when the moments are read (a weak spring left stretched by the tibia's travel
        carries enough to move the unbalanced moments). Where load control fails past
        ``least_share`` of the way, that equilibrium is kept; with ``traverse_first`` the bodies
        creep from the start (``KneeRun.reach_released``, with ``balanced`` its fallback). Returns
        the solves made and the share of the step reached."""
        o = self.options
        n = max(at_least, math.ceil(change_N / o.force_step_N), math.ceil(change_deg / o.rotation_step_deg))
        solves, passes, share = self.run.reach_released(
            name, target, increments=n, least_share=least_share, traverse_first=traverse_first, balanced=balanced
        )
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
        prob = build_moment_problem(
            self.pose,
            ins.hip_moment,
            ins.knee_moment,
            ins.ankle_dorsiflexion_moment_Nm,
            o.mode,
            knee=FEKneeLeverArms(arms, self.equations),
            options=opt,
        )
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
        return {
            "model": self.knee.name,
            "knee_fingerprint": self.knee.fingerprint(),
            "cohort": self.cohort.name,
            "stance_pct": self.instant.stance_pct,
            "mode": o.mode,
            "tolerance_Nm": o.tolerance_Nm,
            "adduction": o.adduction,
            "internal_rotation": o.internal_rotation,
            "dofs": int(self.run.solver.u.size),
            **(
                {"start_state": f"{self.start_state.model} {self.start_state.info['knee_fingerprint']}"}
                if self.start_state is not None
                else {}
            ),
        }

    def _save(self, path, it: _Iteration, elapsed_s: float) -> None:
        """Write the iteration's state to ``path`` (a checkpoint), if one is asked for."""
        if path is None:
            return

        arrays = self.run.snapshot()
        if self.prestrained is not None:
            arrays.update(state_arrays("prestrained_", self.prestrained))
        info = {
            "identity": self._identity(),
            "options": repr(self.options),
            "iteration": it.as_dict(),
            "log": self.run.log,
            "forces_N": self.forces_N,
            "optimizer_fallbacks": self.optimizer_fallbacks,
            "elapsed_s": elapsed_s,
            "passive_path": self.passive_path,
        }
        write_checkpoint(path, arrays, info)

    def _resume(self, path) -> tuple[_Iteration, float] | None:
        """Restore the state a checkpoint at ``path`` holds; None where there is none. A checkpoint
        of another knee, instant or options is an error that names the file and what differs."""

        if path is None or not Path(path).exists():
            return None
        arrays, info = read_checkpoint(path)
        # both ways: a checkpoint of a start-stateed instant is not the plain instant's
        differ = identity_differences(info["identity"], self._identity())
        if differ:
            raise ValueError(
                f"{path}: a checkpoint of another computation ({'; '.join(differ)}); "
                "remove it to start this instant afresh"
            )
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

    def solve(
        self,
        on_iteration: Callable[[IterationRecord], None] | None = None,
        start: dict | None = None,
        checkpoint=None,
        start_state: StartState | None = None,
    ) -> InstantResult:
        """The instant's iteration; ``on_iteration`` is called with each iteration's record;
        ``start``: a prestrained state (``state()`` of another instant's driver after its prestrain)
        to begin from instead of solving it again. ``checkpoint``: a file (``.npz``) to which the
        state is written after the prestrain, the rotation, the distal loads and every muscle step;
        if it exists, the instant goes on from the state it holds, and the result is the
        uninterrupted one. ``start_state``: the final state of this instant solved on another mesh
        of the knee (``knee.transfer``): the prestrain, rotation and distal loads are replaced by
        one solve from that state, under the loads of its muscle forces, and the muscle iteration
        goes on from there."""
        o = self.options
        self.prestrained = None
        self.start_state = start_state
        t0 = time.perf_counter()
        counters = self.timing_counters()
        on_iteration = on_iteration or (lambda *_: None)
        zero = np.zeros(3)
        converged, message, out_of_reach = False, "", ""
        it = _Iteration(history=[], all_forces={}, relaxation=o.relaxation)
        stepped_short = None  # the out-of-reach demand the muscle step being solved stepped towards
        try:
            resumed = self._resume(checkpoint)
            if resumed is not None:
                it, elapsed = resumed
                t0 -= elapsed
            phases = self._loading_phases(start) if start_state is None else [self._warm_phase(start_state)]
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
                history.append(
                    IterationRecord(k, mu.tolist(), _groups(it.all_forces), newton, time.perf_counter() - t0, it.note)
                )
                note = ""
                on_iteration(history[-1])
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
                    if _iterations_without_progress(history, OUT_OF_REACH_PROGRESS) >= o.out_of_reach_patience:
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
                stepped_short = short
                _, share = self._solve(
                    f"muscles {k + 1}", self.loads(self.angles_rad, 1.0, new), change, least_share=LEAST_STEP_SHARE
                )
                stepped_short = None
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
            if stepped_short is not None and not out_of_reach:
                # the knee found no equilibrium under forces stepped towards a demand the muscles
                # cannot meet: the held rotation, not the knee, stopped the instant (on the
                # built-in knee, 25 % of stance: 3.3 kN medially under the closest adduction demand)
                out_of_reach = stepped_short.equation
                message = f"{message} (in a muscle step towards the closest demand: {stepped_short})"
        all_forces, history = it.all_forces, it.history
        state = instant_state(self) if self.run.solver.last is not None else {}
        wrench = {
            "force_N": self.wrench.force_N.tolist(),
            "moment_Nm": self.wrench.moment_Nm.tolist(),
            "line_offset_mm": self.wrench.line_offset_mm,
        }
        names = list(muscle_table()) if o.mode == "global" else sorted(set(all_forces) | set(self.forces_N))
        muscles = {n: float(all_forces.get(n, self.forces_N.get(n, 0.0))) for n in names}
        wall = time.perf_counter() - t0 + self.passive_path.get("seconds", 0.0)
        angles = [float(a) for a in self.pose.knee]
        if self.run.solver.last is not None:
            for i, a in enumerate(np.degrees(self.knee_angles_rad())):
                if i not in self.held:  # where the knee took its free rotations
                    angles[i] = float(a)
        return InstantResult(
            self.instant.stance_pct,
            self.cohort.name,
            o.mode,
            self.knee.name,
            converged,
            message,
            history,
            muscles,
            state,
            wrench,
            list(self.run.log),
            wall,
            tuple(angles),
            self.passive_path,
            out_of_reach,
            timing={k: v - counters[k] for k, v in self.timing_counters().items()},
        )

    def timing_counters(self) -> dict[str, float]:
        """Running totals of the FE problem's and the linear solver's work in this driver: the
        problem's evaluations (residual, and tangent where asked) and their seconds, of which
        contact (search and integration); the factorisations (or preconditioner set-ups) and
        linear solves and their seconds. An instant's ``timing`` is their change over it."""
        timing = self.run.layout.problem.timing
        totals = self.run.solver.totals
        return {
            "evaluations": timing["evaluations"],
            "evaluate_s": timing["evaluate_s"],
            "contact_s": timing["contact_s"],
            **totals,
        }

    def _warm_phase(self, start_state: StartState) -> Callable[[], dict[str, float]]:
        """The loading phase of an instant started from ``start_state``: its state carried onto
        this knee (``StartState.state_on``), and the loads of its muscle forces solved from it, the
        bodies creeping from there to this knee's equilibrium on re-anchored springs
        (``_solve`` with ``traverse_first``): the first pass lets the deformation settle onto
        this mesh with the bodies held near their carried-over pose; where it fails, the state's
        imbalance (the tissues' and the bodies') is shed over ``START_IMBALANCE_INCREMENTS`` increments
        (``KneeRun.balancing_loads``). With the weak springs alone Newton sits on the tibia's soft
        rotation for all its iterations, hence the traverse. Returns every muscle's force."""

        def phase() -> dict[str, float]:
            forces = start_state.muscles_N
            self.forces_N = {m.name: float(forces.get(m.name, 0.0)) for m in self.muscles}
            target = self.loads(self.angles_rad, 1.0, self.forces_N)
            balanced = start_state.impose_on(self.run, target, "start state", START_IMBALANCE_INCREMENTS)
            self._solve("start state", target, 0.0, traverse_first=True, balanced=balanced)
            return {k: float(v) for k, v in forces.items()}

        return phase

    def prestrain_state(self) -> dict | None:
        """Solve the ligament prestrain alone (METHOD 6 step 1) and return the state, for
        instants of the same knee to start from (``solve(start=...)``)."""
        self._loading_phases(None)[0]()
        return self.prestrained

    def _loading_phases(self, start: dict | None) -> list:
        """METHOD 6 steps 1 to 3 as three solves, in order: prestrain, rotate, apply the distal
        loads (no muscle forces); ``start``: a prestrained state to adopt instead of solving it."""
        o = self.options
        zero = np.zeros(3)
        preload = o.run.preload_N
        deg = float(np.degrees(np.abs(self.angles_rad[list(self.held)])).max())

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

        return [prestrain, rotate, distal_loads]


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
        return {
            "history": [vars(h) for h in self.history],
            "all_forces": self.all_forces,
            "relaxation": self.relaxation,
            "note": self.note,
            "next": self.next,
            "logged": self.logged,
            "loaded": self.loaded,
        }

    @classmethod
    def from_dict(cls, d: dict) -> _Iteration:
        return cls(
            [IterationRecord(**h) for h in d["history"]],
            dict(d["all_forces"]),
            float(d["relaxation"]),
            d["note"],
            int(d["next"]),
            int(d["logged"]),
            int(d.get("loaded", 3)),
        )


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


def solve_instant(
    knee: Knee,
    cohort: str | Cohort = "normal",
    stance: float = 25.0,
    mode: str = "global",
    options: DriverOptions | None = None,
    on_iteration=None,
    start_from=None,
) -> InstantResult:
    """Muscle forces and the knee's passive response at one instant (METHOD section 6).
    ``on_iteration``: called with each muscle iteration's ``IterationRecord``.
    ``start_from``: a final state a stance run kept of this instant on another mesh of the knee
    (``instants/stance_PPP.state.npz``, ``knee.transfer``), to start from. A held rotation
    out of the muscles' reach is released as ``options.out_of_reach`` says (``solve_releasing``)."""
    cohort = load_cohort(cohort) if not isinstance(cohort, Cohort) else cohort
    knee = knee.for_side(cohort.side)
    options = replace(options or DriverOptions(), mode=mode)
    start_state = None
    if start_from is not None:
        start_state = StartState.read(start_from, matching_meta(cohort.name, options), float(stance), knee=knee)

    def attempt(o: DriverOptions, start: StartState | None, *_) -> tuple[InstantDriver, InstantResult]:
        driver = InstantDriver(knee, cohort, float(stance), o)
        return driver, driver.solve(on_iteration, start_state=start)

    result, _, _ = solve_releasing(attempt, options, start_state)
    return result
