"""A loaded knee's FE problem and what a study reads off its state (METHOD 4.1, 6)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from warpknee.fe.contact import ContactOptions
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import STEP_FAILURES, ConvergenceError, NewtonOptions, NewtonSolver, StepStats
from warpknee.geometry.clearance import unpaired_clearance
from warpknee.knee import Knee

COMPARTMENTS = ("medial", "lateral")


@dataclass
class KneeRunOptions:
    """Solver settings shared by the knee studies."""

    device: str = "cpu"
    linear: str = "direct"
    # the direct solver's fill-reducing ordering: "auto" (nested dissection on large tangents,
    # the refined knee's; minimum degree on small ones), "nested-dissection" or a SuperLU permc_spec
    ordering: str = "auto"
    # the direct solver's library: "auto" (MKL's PARDISO on large tangents, the refined knee's,
    # where installed; else SuperLU), "pardiso" or "superlu" (fe/linear/direct.py)
    direct_backend: str = "auto"
    # PARDISO's factor: "mixed" (float32, each answer refined in float64 to 1e-10 of its
    # right-hand side; on the refined knee's loaded tangents half the factorisation time) or
    # "double" (fe/linear/direct.py)
    direct_precision: str = "mixed"
    # converged when the free residual is below atol (N) or rtol of the largest load or
    # reaction. Newton's residual stalls near 1e-5 of the load: the tangent leaves out how the
    # contact overlaps move as the surfaces slide (docs/contact.md)
    rtol: float = 5e-5
    atol: float = 5e-3
    # the increments before a step's last converge to this (NewtonOptions.path_rtol; None: rtol):
    # on the simplified knee's 5 % and 50 % instants 1e-3 took 113 and 142 Newton iterations
    # against 132 and 156, to the same muscle forces within 0.3 N; 1e-2 moved the 50 % instant's
    # muscle steps enough to need one more of them
    path_rtol: float | None = 1e-3
    max_iterations: int = 30
    # an increment that has not lowered its residual by 10 % in this many iterations is cut
    # back at once (NewtonOptions.stall_iterations); 0: it runs to max_iterations
    stall_iterations: int = 8
    krylov_vectors: int = 8  # Newton-Krylov correction of slow iterations (NewtonOptions)
    gap_tolerance: float = 0.01  # mm, 0.5 % of the cartilage thickness
    # mm of gap over which contact pressure rises smoothly at first touch (ContactOptions)
    contact_smoothing: float = 0.0
    # slave boundary nodes without constraints of their own (ContactOptions.merge_boundary)
    merge_boundary: bool = True
    # mortar tangent with the overlaps' motion (ContactOptions.overlap_tangent): on the loaded
    # stance instants the analytic blocks were off by 37 % along Newton's direction
    overlap_tangent: bool = True
    # the hexahedra's share of the volumetric potential on the element's mean dilatation, the
    # rest on the Gauss points (kernels/hex8.py; 1: locking-free, 0: full integration). Mean
    # dilatation alone resists only the element's mean volume change, so under a concentrated
    # contact a Gauss point's volume can collapse: at 25 % stance it fell to 0.40 and an element
    # of the medial femoral cartilage inverted in the first muscle step, which completes with
    # 0.9 (Gauss points at 0.45, a tip deflection within 4 % of the locking-free one at nu 0.45)
    mean_dilatation: float = 0.9
    # augmented-Lagrangian rounds after every increment of a step, or only after its last
    augment_each_increment: bool = False
    # weak grounded springs on the free bodies (N/mm, N mm/rad): they hold a body whose contacts
    # are still open; the loads they carry are reported
    stabilization: tuple[float, float] = (2.0, 500.0)
    # the passive studies re-anchor the springs at each converged level and solve it again, until
    # they carry less than these (N, N mm) or after ``settle_passes`` passes
    settle_force_N: float = 0.2
    settle_moment_Nmm: float = 20.0
    settle_passes: int = 3
    # near a limit point, tightening a settled level can move the bodies onto the springs again
    # (``reach_tightened``): they are released and the level tightened again, this many rounds
    release_rounds: int = 3
    # a level that load control cannot reach, because the joint snaps through a limit point of
    # its rotational stability, is traversed quasi-statically (``KneeRun.traverse``): springs
    # of traverse_stiffness (N/mm, N mm/rad) at the start, anchored at the last equilibrium and
    # re-anchored after each solve, like viscous damping over pseudo-time. Load control gives up
    # after traverse_after_cutbacks cutbacks then; with traverse_passes 0 a failing level fails
    traverse_stiffness: tuple[float, float] = (50.0, 5.0e4)
    traverse_passes: int = 60
    traverse_after_cutbacks: int = 3
    # the passive studies then tighten each level to final_rtol (and final_atol, N): cheap from a
    # converged state, and what the tibia's equilibrium to 1e-6 of the load needs
    final_rtol: float = 1e-6
    final_atol: float = 1e-6
    quadriceps_tone_N: float = 20.0  # along the femoral axis on the patella, keeps it seated
    preload_N: float = 20.0  # axial, closes the joint before the ligaments are prestrained


@dataclass
class KneeRun:
    knee: Knee
    layout: object
    solver: NewtonSolver
    options: KneeRunOptions
    log: list[dict] = field(default_factory=list)
    held_rotations: tuple[int, ...] = (0,)
    # told, in words, when a solve takes another way (load control failed: kept or traversed)
    notify: Callable[[str], None] | None = None
    # told of every FE solve as it is logged (its log entry): long runs' progress
    on_solve: Callable[[dict], None] | None = None

    @classmethod
    def start(cls, knee: Knee, options: KneeRunOptions, held_rotations: tuple[int, ...] = (0,),
              points: list | None = None) -> KneeRun:  # fmt: skip
        """Femur fixed; the tibia's JCS angles ``held_rotations`` (0 flexion, 1 adduction, 2
        internal rotation) held or prescribed, its other angles and its translations free; the
        patella free. ``points``: extra body points (muscle insertions)."""
        held = ([], list(held_rotations))
        free_angles = [i for i in range(3) if i not in held_rotations]
        # only the free angles of the tibia need the weak stabilising spring
        stab = {"tibia": options.stabilization if free_angles else (options.stabilization[0], 0.0),
                "patella": options.stabilization}  # fmt: skip
        contact = ContactOptions(gap_tolerance=options.gap_tolerance, smoothing=options.contact_smoothing,
                                 merge_boundary=options.merge_boundary,
                                 overlap_tangent=options.overlap_tangent)  # fmt: skip
        layout = knee.build(options.device, body_fixed={"tibia": held}, contact=contact, points=points,
                            stabilization=stab, mean_dilatation=options.mean_dilatation)  # fmt: skip
        prob = layout.problem
        solver = NewtonSolver(
            prob,
            make_linear_solver(options.linear, **_linear_options(options)),
            NewtonOptions(
                rtol=options.rtol,
                atol=options.atol,
                max_iterations=options.max_iterations,
                krylov_vectors=options.krylov_vectors,
                stall_iterations=options.stall_iterations,
                augment_each_increment=options.augment_each_increment,
                path_rtol=options.path_rtol,
            ),
        )
        solver.loads.prestrain = 0.0
        solver.describe_node = node_names(knee, layout)
        return cls(knee, layout, solver, options, held_rotations=tuple(held_rotations))

    def loads(self, axial_N: float = 0.0, flexion_deg: float | None = None):
        """Load state: tibial axial force (N, pushing the tibia up into the femur), the
        quadriceps tone, full ligament prestrain and, if given, the tibia's flexion angle."""
        prob, lay = self.layout.problem, self.layout
        t = prob.zero_loads()
        t.force[lay.translation_node("tibia"), 1] = axial_N
        t.force[lay.translation_node("patella"), 1] = self.options.quadriceps_tone_N
        if flexion_deg is not None:
            t.displacement[lay.rotation_node("tibia"), 0] = np.radians(flexion_deg)
        return t

    def solve(self, name: str, target, increments: int = 1) -> StepStats:
        t0 = time.perf_counter()
        try:
            stats = self.solver.run_step(name, target, increments)
        except Exception as exc:
            self.log.append({"step": name, "failed": str(exc), "seconds": time.perf_counter() - t0})
            self._solved()
            raise
        self.log.append({"step": name, "newton_iterations": stats.newton_iterations,
                         "linear_iterations": stats.linear_iterations, "augmentations": stats.augmentations,
                         "cutbacks": stats.cutbacks, "augmentation_failures": stats.augmentation_failures,
                         "failed_newton_iterations": stats.failed_iterations,
                         "factor_seconds": stats.setup_seconds, "linear_solve_seconds": stats.linear_seconds,
                         "seconds": time.perf_counter() - t0})  # fmt: skip
        self._solved()
        return stats

    def _solved(self) -> None:
        if self.on_solve is not None:
            self.on_solve(self.log[-1])

    def solve_level(self, name: str, target, increments: int = 1, least_share: float = 1.0) -> tuple[int, float]:
        """Solve one level of a passive study; if load control fails (a limit point), traverse
        it with re-anchored springs (``traverse``). Where load control fails after converging
        at least ``least_share`` of the way (a load factor), that equilibrium is kept instead
        of traversing. Returns the solves logged and the share of the level reached."""
        o, newton = self.options, self.solver.options
        if o.traverse_passes <= 0 and least_share >= 1.0:
            self.solve(name, target, increments)
            return 1, 1.0
        cutbacks, newton.max_cutbacks = newton.max_cutbacks, min(newton.max_cutbacks, o.traverse_after_cutbacks)
        try:
            self.solve(name, target, increments)
            return 1, 1.0
        except STEP_FAILURES as exc:
            failure = str(exc)
            if self.solver.reached >= least_share:
                self.log[-1]["reached"] = self.solver.reached
                self._tell(f"{failure}; the equilibrium at {self.solver.reached:.0%} of the way is kept")
                return 1, self.solver.reached
            if o.traverse_passes <= 0:
                raise
        finally:
            newton.max_cutbacks = cutbacks
        self._tell(f"{failure}; traversing it with re-anchored springs")
        return 1 + self.traverse(name, target, increments, failure), 1.0

    def _tell(self, text: str) -> None:
        if self.notify is not None:
            self.notify(text)

    def reach_released(self, name: str, target, increments: int = 1, least_share: float = 1.0,
                       traverse_first: bool = False, balanced: tuple | None = None,
                       give_up_first: bool = False) -> tuple[int, int, float]:  # fmt: skip
        """Reach ``target`` (``solve_level``) and release the stabilising springs (``settle``), so
        the knee alone holds the free bodies. Load control can converge just past a limit point
        with the weak springs holding the knee, and softening them then fails: if the springs
        are still loaded, the bodies creep on (``traverse``) and are settled again. With
        ``least_share`` below 1, a load-control failure past that share keeps the equilibrium
        reached, and it is the one released (at its loads, ``solver.loads``). With
        ``traverse_first`` the bodies creep to the equilibrium from the start (``traverse``),
        without trying load control: for a state known to lie off equilibrium along the bodies'
        soft modes (another mesh's solution carried over), where Newton with the weak springs
        alone sat on the tibia's rotation for its 30 iterations; ``balanced`` and
        ``give_up_first``: what its first failed pass does (``traverse``). Returns the solves,
        the settle passes made and the share of ``target`` reached."""
        if traverse_first:
            solves = self.traverse(name, target, increments, "started away from equilibrium", balanced, give_up_first)
            share = 1.0
        else:
            solves, share = self.solve_level(name, target, increments, least_share)
        if share < 1.0:
            target = self.solver.loads.copy()
        passes = self.settle(name, target)
        if not self.springs_released() and self.options.traverse_passes > 0:
            solves += self.traverse(name, target, 1, "settling left the springs loaded")
            passes += self.settle(name, target)
        return solves, passes, share

    def reach_tightened(self, name: str, target, increments: int = 1, traverse_first: bool = False,
                        balanced: tuple | None = None,
                        give_up_first: bool = False) -> tuple[int, int, bool]:  # fmt: skip
        """``reach_released`` (with ``traverse_first``, ``balanced`` and ``give_up_first``, for a
        level started from another mesh's state), then ``tighten``, as the passive studies solve each level. Near a
        limit point of the joint, the equilibrium at the study tolerance can lie far from the
        exact one: a residual r leaves a body r/k from it, and the stiffness k falls towards zero
        there. Tightening then moves the bodies on, onto the springs again; they are released
        again and the level tightened again, up to ``release_rounds`` rounds. Returns the solves
        logged (tightening included), the settle passes and whether the last tightening reached
        the final tolerance."""
        solves, passes, _ = self.reach_released(name, target, increments, traverse_first=traverse_first,
                                                balanced=balanced, give_up_first=give_up_first)  # fmt: skip
        tight, rounds = self.tighten(name, target), 1
        if tight and not self.springs_released():
            # settle again at the final tolerance: at the study's, the bodies would go back
            # to where the residual leaves them r/k away, and the tightening move them on
            with self._final_tolerance():
                passes += self.settle(name, target)
        while not self.springs_released() and rounds < self.options.release_rounds:
            more, more_passes, _ = self.reach_released(name, target)
            solves, passes = solves + more, passes + more_passes
            tight, rounds = self.tighten(name, target), rounds + 1
        return solves + rounds, passes, tight

    @contextmanager
    def _final_tolerance(self):
        """Newton at the options' ``final_rtol`` and ``final_atol`` inside the block."""
        newton = self.solver.options
        saved = newton.rtol, newton.atol
        newton.rtol, newton.atol = self.options.final_rtol, self.options.final_atol
        try:
            yield
        finally:
            newton.rtol, newton.atol = saved

    def traverse(self, name: str, target, increments: int, failure: str = "", balanced: tuple | None = None,
                 give_up_first: bool = False) -> int:  # fmt: skip
        """Reach ``target`` from the last equilibrium through a snap-through, quasi-statically.
        The springs of the free bodies are anchored at the state with ``traverse_stiffness``, so
        the stiffened problem has a nearby equilibrium; after each solve they are re-anchored and
        the bodies creep on towards where the knee alone is in equilibrium, which they have
        reached when the springs carry under the settle thresholds. A solve that fails (the
        springs too soft for the knee's negative stiffness there) is retried from the same state
        with springs four times stiffer; a pass whose unbalanced load fell by less than half
        halves them (it crept too slowly). The energy the springs held before each re-anchoring,
        which the traverse takes out of the system, is logged as ``dissipated_Nmm``. The springs
        then get their nominal stiffness back, still carrying the small loads left. Raises
        ConvergenceError after ``traverse_passes`` passes or at 1000 times the start stiffness.
        ``balanced``: (loads, increments), loads under which the starting state is balanced
        (``balancing_loads``): where the first pass fails, the passes go on from them instead,
        ramped to ``target`` over that many increments, the springs as they were; a pass posed
        at ``target`` at once has nothing to ramp and could only be retried whole. With
        ``give_up_first``, a failed first pass raises at once instead (the caller has another way
        to the target). Returns the solves logged (``stabilised`` set on each)."""
        o, prob = self.options, self.layout.problem
        nominal = prob.spring_stiffness()
        n = len(prob.body_springs)
        # only springs that act are used (a held angle has none): a spring on a prescribed dof
        # would add to the reactions the driver reads
        start = np.where(nominal > 0, np.maximum(nominal, np.repeat(o.traverse_stiffness, n)), 0.0)
        floor = 0.1 * np.max(nominal / np.where(start > 0, start, np.inf))

        def unbalanced() -> float:
            """The springs' largest load as a multiple of the settle thresholds."""
            return max(max(np.linalg.norm(f) / o.settle_force_N, np.linalg.norm(m) / o.settle_moment_Nmm)
                       for f, m in prob.spring_loads(self.solver.u).values())  # fmt: skip

        scale, solves, reached, last = 1.0, 0, False, np.inf
        newton = self.solver.options
        # the passes are a path: their contact multipliers stay as they are, and the gaps are
        # closed once, at the state the traverse reaches (``close_gaps``). On the refined knee
        # at 75 % stance a pass spent 2 to 5 Newton iterations and then 300 s or more in an
        # augmentation round, pass after pass
        augment, newton.augment = newton.augment, False
        try:
            for _ in range(o.traverse_passes):
                dissipated = prob.spring_energy(self.solver.u)
                prob.set_springs(scale * start, self.solver.u)
                prob.anchor_springs(self.solver.u)
                try:
                    self.solve(f"{name} (stabilised {solves + 1})", target, 1 if reached else increments)
                except STEP_FAILURES:
                    self.log[-1].update(stabilised=True, dissipated_Nmm=dissipated)
                    solves += 1
                    if give_up_first and not reached:
                        raise
                    if balanced is not None and not reached:
                        loads, increments = balanced
                        balanced = None
                        self.set_state({**self.state(), "loads": loads})  # the failed pass left the state
                        self.log[-1]["then"] = f"the state's imbalance shed over {increments} increments"
                        continue
                    scale *= 4.0
                    if scale > 1e3:
                        raise ConvergenceError("no equilibrium even with springs 1000 times stiffer") from None
                    continue
                self.log[-1].update(stabilised=True, dissipated_Nmm=dissipated)
                solves, reached = solves + 1, True
                now = unbalanced()
                if now <= 1.0:
                    break
                if now > 0.5 * last:
                    scale = max(0.5 * scale, floor)
                last = now
            else:
                raise ConvergenceError(f"the springs still carry load after {o.traverse_passes} re-anchoring passes")
        except STEP_FAILURES as exc:
            raise ConvergenceError(f"{failure}; then traversed with re-anchored springs: {exc}") from None
        finally:
            newton.augment = augment
            prob.set_springs(nominal, self.solver.u)
        return solves + self.close_gaps(f"{name} (stabilised {solves})", target)

    def close_gaps(self, name: str, target) -> int:
        """Where the state penetrates beyond the gap tolerance, solve ``target`` again from it with
        the augmented-Lagrangian rounds on (a round that fails keeps the state before it, as in
        any step). Returns the solves logged (0 or 1)."""
        if not self.solver.options.augment or not self.layout.problem.penetrating():
            return 0
        try:
            self.solve(f"{name}, gaps closed", target)
        except STEP_FAILURES:
            pass  # the state reached is an equilibrium of the target: it is kept, its gaps as they are
        self.log[-1]["gaps_closed"] = True
        return 1

    def settle(self, name: str, target) -> int:
        """Release the stabilising springs from a converged level: re-anchor them at the state,
        soften them tenfold and solve ``target`` again, until the loads they carry fall below the
        options' thresholds (or after ``settle_passes`` passes). A body that only the springs
        held along some direction (a patella sliding down its trochlea) then moves on to where
        the knee itself holds it. The springs get their stiffness back for the next step, still
        carrying the small loads of the last pass, which are reported. A pass that fails leaves the
        state of the one before; it fails at its first failed increment, since its loads are the
        state's own (``NewtonSolver.run_step`` cuts back nothing then), and the level goes on with
        ``traverse``. Returns the solves made (each logged)."""
        o, prob = self.options, self.layout.problem
        stiffness = prob.spring_stiffness()
        small = self.springs_released
        passes = 0
        try:
            while passes < o.settle_passes and not small():
                before = prob.spring_state()
                prob.anchor_springs(self.solver.u)
                prob.scale_springs(0.1)
                passes += 1
                try:
                    self.solve(f"{name} (settle {passes})", target)
                except STEP_FAILURES:
                    # the level itself converged: keep the state of the pass before, with its springs
                    prob.restore_springs(before)
                    break
        finally:
            prob.set_springs(stiffness, self.solver.u)
        return passes

    def state(self) -> dict:
        """The solver's converged state (copies): displacements, loads and contact multipliers."""
        solver = self.solver
        return {"u": solver.u.copy(), "loads": solver.loads.copy(), "multipliers": solver._multipliers()}

    def snapshot(self) -> dict[str, np.ndarray]:
        """The solver's state as named arrays, for a checkpoint: displacements, loads, contact
        multipliers and the stabilising springs (``restore`` puts it back)."""
        arrays = state_arrays("", self.state())
        arrays.update(zip(("spring_k", "spring_anchor"), self.layout.problem.spring_state(), strict=True))
        return arrays

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        """Put back a ``snapshot``: the solver's state, and its evaluation there."""
        # the springs first: the evaluation in ``set_state`` includes the loads they carry
        self.layout.problem.restore_springs((arrays["spring_k"], arrays["spring_anchor"]))
        self.set_state(arrays_state("", arrays, self.layout.problem))

    def set_state(self, state: dict) -> None:
        """Displacements, loads and contact multipliers (``{"u", "loads", "multipliers"}``)."""
        solver = self.solver
        solver.u = state["u"].copy()
        solver.loads = state["loads"].copy()
        solver._restore_multipliers(state["multipliers"])
        solver.last = self.layout.problem.evaluate(solver.u, solver.loads, want_tangent=False)

    def balancing_loads(self, target) -> tuple[object, dict[str, float]]:
        """``target`` plus the residual the current state leaves at the free mesh nodes under it:
        loads under which the tissues are in equilibrium at the state (the bodies are not; their
        imbalance is the traverse springs' to take). A solve from these loads to ``target``
        sheds the tissues' imbalance gradually, with cutbacks where an increment fails, where a
        solve posed at ``target`` at once has nothing to ramp and stops at its first failure.
        Returns the loads and the imbalance's size: the largest nodal force and the sum of
        their magnitudes (N)."""
        prob = self.layout.problem
        residual = prob.evaluate(self.solver.u, target, want_tangent=False).residual
        rows = ~prob.fixed.copy()
        rows[self.layout.rigid.t_base :] = False  # the bodies' own rows (translations, rotations)
        shed = np.where(rows, residual, 0.0)  # internal - external: added to the external loads
        start = target.copy()
        start.force = start.force + shed
        norms = np.linalg.norm(shed, axis=1)
        return start, {"largest_N": float(norms.max(initial=0.0)), "total_N": float(norms.sum())}

    def springs_released(self) -> bool:
        """Whether the stabilising springs carry under the settle thresholds: the knee alone
        holds the bodies."""
        o = self.options
        return all(np.linalg.norm(f) <= o.settle_force_N and np.linalg.norm(m) <= o.settle_moment_Nmm
                   for f, m in self.layout.problem.spring_loads(self.solver.u).values())  # fmt: skip

    def tighten(self, name: str, target) -> bool:
        """Solve ``target`` again from the converged state to the options' ``final_rtol`` and
        ``final_atol``. If Newton stalls before, the state converged to the study tolerance is
        kept. Returns whether the tighter tolerance was reached (the solve is logged either way)."""
        # the loads do not change: NewtonSolver.run_step cuts nothing back, which would only
        # repeat the stall
        try:
            with self._final_tolerance():
                self.solve(f"{name} (tighten)", target)
            return True
        except STEP_FAILURES:
            return False

    # -- reading the state ----------------------------------------------------------------
    def contact(self) -> dict:
        """Per pair, then per compartment: tibial load through the menisci (covered) and
        cartilage on cartilage (uncovered), contact areas and pressures on the tibial plateau."""
        pairs = {p.name: p for p in self.layout.problem.contact.pairs}
        out = {"pairs": {n: _pair_summary(p.report()) for n, p in pairs.items()}}
        for side in COMPARTMENTS:
            tf, mt = pairs[f"tf_{side}"], pairs[f"mt_{side}"]
            uncovered = _resultant(tf, f"tibial cartilage {side} articular")
            covered = _resultant(mt, f"tibial cartilage {side} articular")
            nodes, pressure, area = self.plateau_pressure(side)
            on = pressure > 0
            out[f"tf_{side}"] = {
                "force_N": float(np.linalg.norm(uncovered + covered)),
                "covered_N": float(np.linalg.norm(covered)),
                "uncovered_N": float(np.linalg.norm(uncovered)),
                "area_mm2": float(area[on].sum()),
                "peak_MPa": float(pressure.max(initial=0.0)),
                "mean_MPa": float((pressure[on] * area[on]).sum() / area[on].sum()) if on.any() else 0.0,
            }
        out["pf"] = self.patellar_contact()
        total = sum(out[f"tf_{s}"]["force_N"] for s in COMPARTMENTS)
        menisci = sum(out[f"tf_{s}"]["covered_N"] for s in COMPARTMENTS)
        out["menisci_share"] = menisci / total if total > 0 else 0.0
        return out

    def patellar_contact(self) -> dict:
        """The patella's contact over every pair its articular surface is in: the trochlea
        (``pf``) and, in a knee whose trochlea runs down onto the condyles, the condyles
        (``pc_medial``, ``pc_lateral``). Force (N, the resultant on the patella), area (mm^2),
        peak and mean (force over area) pressure."""
        name = "patellar cartilage articular"
        pairs = [p for p in self.layout.problem.contact.pairs if name in (p.a.name, p.b.name)]
        _, force, area = _surface_loads(pairs, name)
        pressure = np.linalg.norm(force, axis=1) / area
        on = pressure > 0
        total = float(np.linalg.norm(force.sum(axis=0)))
        bearing = float(area[on].sum())
        mean = total / bearing if bearing > 0 else 0.0
        return {"force_N": total, "covered_N": 0.0, "uncovered_N": total, "area_mm2": bearing,
                "peak_MPa": float(pressure.max(initial=0.0)), "mean_MPa": mean}  # fmt: skip

    def plateau_pressure(self, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tibial plateau nodes, their contact pressure (MPa) from femur and meniscus together,
        and their tributary areas (mm^2)."""
        pairs = {p.name: p for p in self.layout.problem.contact.pairs}
        nodes, force, area = _surface_loads([pairs[f"tf_{side}"], pairs[f"mt_{side}"]],
                                            f"tibial cartilage {side} articular")  # fmt: skip
        return nodes, np.linalg.norm(force, axis=1) / area, area

    def ligaments(self) -> dict[str, float]:
        return {n: v["force_N"] for n, v in self.layout.problem.springs.report().items()}

    def tibial_spines(self) -> dict[str, dict]:
        """Per rigid stop (the tibial spines): the notch wall's push (N) and the gap (mm,
        negative where it presses), at the last evaluation; empty for a knee without them."""
        stops = self.layout.stops
        return stops.report() if stops is not None else {}

    def tibia(self) -> dict:
        lay, u = self.layout, self.solver.u
        ang = np.degrees(u[lay.rotation_node("tibia")])
        rot = {"flexion": float(ang[0]), "adduction": float(ang[1]), "internal": float(ang[2])}
        return {"translation_mm": u[lay.translation_node("tibia")].tolist(), "rotation_deg": rot}

    def patella(self) -> dict:
        """The patella's pose in the femur frame: the translation of its reference point (mm),
        its Cardan Z-X-Y angles (deg) as flexion (about the femur's -Z, positive as the knee
        flexes), spin (about the floating anterior axis) and tilt (about its own superior axis),
        and ``trochlear_angle_deg``, the polar angle of its reference point about the flexion
        axis (from anterior towards superior), which says where on the trochlea it rides."""
        lay, u = self.layout, self.solver.u
        b = lay.body_index("patella")
        ang = np.degrees(u[lay.rotation_node("patella")])
        t = u[lay.translation_node("patella")]
        x = lay.rigid.centres[b] + t
        return {"translation_mm": t.tolist(),
                "rotation_deg": {"flexion": float(-ang[0]), "spin": float(ang[1]), "tilt": float(ang[2])},
                "trochlear_angle_deg": float(np.degrees(np.arctan2(x[1], x[0])))}  # fmt: skip

    def unpaired_clearance(self) -> dict:
        """How close the surfaces that no contact pair keeps apart come to the parts they must
        stay out of (``knee.unpaired()``) in the current configuration (mm, negative inside;
        geometry.clearance). A negative value means the result holds parts that pass through
        each other, which the model does not resist."""
        mesh = self.knee.mesh
        x = mesh.points + self.solver.u[: mesh.n_nodes]
        return unpaired_clearance(mesh, x, self.knee.unpaired(), self.options.device)

    def stabilization(self) -> dict:
        """Loads carried by the stabilising springs (N, N mm): should be small."""
        prob = self.layout.problem
        names = {prob.rigid.index[n]: n for n in prob.rigid.index}
        return {names[b]: {"force_N": f.tolist(), "moment_Nmm": m.tolist()}
                for b, (f, m) in prob.spring_loads(self.solver.u).items()}  # fmt: skip

    def rotation_stiffness(self) -> dict:
        """Stiffness of the tibia's free JCS rotations at the current equilibrium (N m/deg): the
        inverse of their compliance, each column the response of the linearised knee (tangent
        plus Newton-Krylov) to a unit JCS moment. Its smallest eigenvalue falling towards zero
        as the load grows is a limit point: the joint is losing that rotation's stability, and
        load control cannot follow it further. Empty when every rotation is held."""
        free = [i for i in range(3) if i not in self.held_rotations]
        if not free:
            return {}
        lay, solver = self.layout, self.solver
        r = lay.rotation_node("tibia")
        body = lay.rigid.bodies[lay.body_index("tibia")]
        jcs = body.rotation_axes
        dual = jcs.dual_basis(jcs.rotation(solver.u[r], degrees=False))
        compliance = np.zeros((len(free), len(free)))
        forces = []
        for k in free:
            f = np.zeros_like(solver.u)
            f[r] = 1e3 * dual[:, k]  # the moment vector (N mm) whose JCS component k is 1 N m
            forces.append(f)
        for col, (du, _) in enumerate(solver.linear_responses(solver.loads, forces)):
            compliance[:, col] = np.degrees(du[r, free])
        stiffness = np.linalg.inv(compliance)
        names = ("flexion", "adduction", "internal")
        return {"angles": [names[k] for k in free], "compliance_deg_per_Nm": compliance.tolist(),
                "stiffness_Nm_per_deg": {names[k]: float(stiffness[i, i]) for i, k in enumerate(free)},
                "smallest_Nm_per_deg": float(np.linalg.eigvalsh(0.5 * (stiffness + stiffness.T)).min())}  # fmt: skip

    def tibia_balance(self, axial_N: float) -> dict:
        """Equilibrium of the tibia: the residual at its free dofs against the applied load."""
        lay = self.layout
        r = self.solver.last.residual
        t = lay.translation_node("tibia")
        free = ~lay.problem.fixed[t]
        return {"residual_N": float(np.linalg.norm(r[t][free])),
                "relative": float(np.linalg.norm(r[t][free]) / max(abs(axial_N), 1.0))}  # fmt: skip


def _linear_options(options: KneeRunOptions) -> dict:
    if options.linear == "direct":
        return {"ordering": options.ordering, "backend": options.direct_backend, "precision": options.direct_precision}
    return {}


def _surface_loads(pairs: list, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nodes of surface ``name``, the contact forces (N) the ``pairs`` it belongs to put on
    them, summed node by node, and the nodes' tributary areas (mm^2)."""
    force = None
    for pair in pairs:
        nodes, f = pair.nodal_forces()[name]
        force = f if force is None else force + f
    surface = pairs[0].a if pairs[0].a.name == name else pairs[0].b
    return nodes, force, surface.node_area


def state_arrays(prefix: str, state: dict) -> dict[str, np.ndarray]:
    """A solver state (``{"u", "loads", "multipliers"}``) as named arrays, names led by ``prefix``."""
    loads = state["loads"]
    out = {f"{prefix}u": state["u"], f"{prefix}displacement": loads.displacement, f"{prefix}force": loads.force,
           f"{prefix}pressure": loads.pressure, f"{prefix}prestrain": np.array(loads.prestrain)}  # fmt: skip
    out.update({f"{prefix}multiplier_{i}": m for i, m in enumerate(state["multipliers"])})
    return {k: np.array(v, copy=True) for k, v in out.items()}


def arrays_state(prefix: str, arrays: dict[str, np.ndarray], problem) -> dict:
    """The solver state ``state_arrays`` wrote with ``prefix``."""
    loads = problem.zero_loads()
    loads.displacement, loads.force = arrays[f"{prefix}displacement"].copy(), arrays[f"{prefix}force"].copy()
    loads.pressure, loads.prestrain = arrays[f"{prefix}pressure"].copy(), float(arrays[f"{prefix}prestrain"])
    n = sum(1 for k in arrays if k.startswith(f"{prefix}multiplier_"))
    return {"u": arrays[f"{prefix}u"].copy(), "loads": loads,
            "multipliers": [arrays[f"{prefix}multiplier_{i}"] for i in range(n)]}  # fmt: skip


def node_names(knee: Knee, layout) -> Callable[[int], str]:
    """A function naming a node of the knee's problem for messages: a body's translation or
    rotation, a muscle point on a body, or a mesh node with its part and place (mm)."""
    rigid = layout.rigid
    mesh = knee.mesh
    part = np.full(mesh.n_nodes, -1, dtype=np.int64)
    names = [n for n in mesh.element_sets if n != "all"]
    for i, name in enumerate(names):
        nodes = np.unique(mesh.hexes[mesh.element_sets[name]])
        part[nodes[part[nodes] < 0]] = i

    def name(node: int) -> str:
        if node >= rigid.r_base:
            return f"the {rigid.bodies[node - rigid.r_base].name}'s rotation"
        if node >= rigid.t_base:
            return f"the {rigid.bodies[node - rigid.t_base].name}'s translation"
        if node >= rigid.point_base:
            return f"point {node - rigid.point_base} on the {rigid.bodies[rigid.slave_of[node]].name}"
        x = ", ".join(f"{v:.1f}" for v in mesh.points[node])
        return f"node {node} of the {names[part[node]] if part[node] >= 0 else 'mesh'} at ({x}) mm"

    return name


def live_progress(run: KneeRun, progress) -> None:
    """On a terminal, one rewritten line per Newton iteration: load factor, iteration, residual."""
    if progress is print and sys.stdout.isatty():

        def live(t: float, it: int, r: float, _lin: int) -> None:
            print(f"\r    increment at {t:5.3f}: Newton {it:3d}, relative residual {r:.1e}   ", end="", flush=True)

        run.solver.on_iteration = live


def solve_line(entry: dict, lead: str = "") -> str:
    """One FE solve as a progress line, from its log entry: its Newton iterations (or why it
    failed) and seconds; ``lead`` says where it belongs (an instant's percentage)."""
    how = f"failed ({entry['failed']})" if "failed" in entry else f"Newton {entry.get('newton_iterations', 0)}"
    return f"  {lead}     solve {entry['step']}: {how}, {entry['seconds']:.1f} s"


def verbose_progress(run: KneeRun, progress, lead: str = "") -> None:
    """A progress line for every FE solve of ``run`` (``solve_line``): for long runs, the
    refined knee's, where a level or an instant takes many minutes. A step ramped over several
    increments also gets a line for each increment before its last, and any step a line for
    each increment that failed and was cut back (``increment_line``): a refined level's load
    control can spend 40 minutes in one solve."""
    run.on_solve = lambda entry: progress(solve_line(entry, lead))

    def increment(name: str, t: float, iterations: int, seconds: float, failure: str | None) -> None:
        if failure is not None or t < 1.0 - 1e-12:
            progress(increment_line(name, t, iterations, seconds, failure, lead))

    run.solver.on_increment = increment


def increment_line(name: str, t: float, iterations: int, seconds: float, failure: str | None = None,
                   lead: str = "") -> str:  # fmt: skip
    """One increment of a step as a progress line: its load factor, its Newton iterations and
    seconds, and why it failed if it did."""
    how = f"failed after {iterations} Newton iterations ({failure})" if failure else f"Newton {iterations}"
    return f"  {lead}       increment of {name} at load factor {t:.4f}: {how}, {seconds:.1f} s"


def level_record(run: KneeRun, axial_N: float, steps: int = 1, settle_passes: int | None = None) -> dict:
    """What the passive studies report at one load level or angle: solver effort (summed over
    the last ``steps`` solves: the level's step, any stabilised traverse of it and its
    settling passes, ``settle_passes`` of them, by default all but the first), contact per
    compartment and pair, ligament forces, the tibia's pose and equilibrium, the loads left on
    the stabilising springs and the tibia's free-rotation stiffness. A failed solve counts its
    time only (its iterations went with it)."""
    done = run.log[-steps:]
    stabilised = [e for e in done if e.get("stabilised")]
    return {
        "newton_iterations": sum(e.get("newton_iterations", 0) for e in done),
        "linear_iterations": sum(e.get("linear_iterations", 0) for e in done),
        "augmentations": sum(e.get("augmentations", 0) for e in done),
        "cutbacks": sum(e.get("cutbacks", 0) for e in done),
        "settle_passes": steps - 1 if settle_passes is None else settle_passes,
        # a traverse through a limit point: its solves and the energy (N mm) re-anchoring took out
        "stabilised_solves": len(stabilised),
        "stabilisation_dissipated_Nmm": sum(e["dissipated_Nmm"] for e in stabilised),
        "seconds": sum(e["seconds"] for e in done),
        "contact": run.contact(),
        "ligaments_N": run.ligaments(),
        "tibial_spines": run.tibial_spines(),
        "tibia": run.tibia(),
        "patella": run.patella(),
        "unpaired_clearance": run.unpaired_clearance(),
        "tibia_balance": run.tibia_balance(axial_N),
        "statics": tibia_statics(run, axial_N),
        "stabilization": run.stabilization(),
        "rotation_stiffness": run.rotation_stiffness(),
    }


def stability_note(levels: list[dict], x_key: str, unit: str) -> str:
    """A sentence on how the smallest free-rotation stiffness of the tibia changed over the
    levels a study reached, for the message of a study that stopped: a stiffness that has
    fallen towards zero means the joint was near a limit point, not that Newton stalled."""
    k = [(lv[x_key], lv["rotation_stiffness"]["smallest_Nm_per_deg"]) for lv in levels if lv.get("rotation_stiffness")]
    if len(k) < 2:
        return ""
    (x0, k0), (x1, k1) = max(k, key=lambda item: item[1]), k[-1]
    if x0 == x1:  # stiffest at the last level reached: the tibia was not the body that gave way
        return (f"the tibia's smallest free-rotation stiffness was highest at the last level reached "
                f"({k1:.3g} N m/deg at {x1:g} {unit})")  # fmt: skip
    note = (f"the tibia's smallest free-rotation stiffness went from {k0:.3g} N m/deg at {x0:g} {unit} "
            f"to {k1:.3g} at {x1:g} {unit}")  # fmt: skip
    if k1 < 0.25 * k0:
        note += " (a limit point of the joint's rotational stability is near)"
    return note


def tibia_statics(run: KneeRun, axial_N: float) -> dict:
    """Forces (N, along Y) on the tibia with its cartilage and menisci as one free body: the
    contact of every pair with one surface on that body and the other off it (the femur on the
    plateaus and menisci), the ligaments at their tibial insertions, the notch walls on the
    tibial spines (across the knee: nothing along Y), the applied axial load and the
    stabilising spring. At a converged state they sum to minus
    ``residual_N``, the Newton residual left on that free body's unconstrained rows."""
    prob, lay = run.layout.problem, run.layout
    parts = [f"tibial cartilage {side}" for side in COMPARTMENTS] + [f"meniscus {side}" for side in COMPARTMENTS]
    contact = np.zeros(3)
    for pair in prob.contact.pairs:
        mine = [s.name for s in (pair.a, pair.b) if any(s.name.startswith(f"{part} ") for part in parts)]
        if len(mine) == 1:  # a pair within the body (meniscus on plateau) exerts no net force on it
            contact += _resultant(pair, mine[0])
    tib = lay.body_index("tibia")
    springs = prob.springs
    fe = springs.fe.numpy()
    on_tibia = prob.rigid.slave_of[springs.ends] == tib
    ligaments = -(fe[on_tibia]).sum(axis=0)
    stab = -prob.spring_loads(run.solver.u)[tib][0] if tib in prob.body_springs else np.zeros(3)
    stops = lay.stops
    spines = stops.forces().sum(axis=0) if stops is not None else np.zeros(3)  # the notch walls' push
    mesh = run.knee.mesh
    nodes = np.unique(np.concatenate([mesh.hexes[mesh.element_sets[n]].ravel() for n in parts]))
    body = np.concatenate([nodes, [lay.translation_node("tibia")]])
    r = np.where(run.solver.free, run.solver.last.residual, 0.0)[body, 1]
    return {"contact_N": float(contact[1]), "ligaments_N": float(ligaments[1]), "applied_N": float(axial_N),
            "spines_N": float(spines[1]), "other_N": float(stab[1]), "residual_N": float(r.sum())}  # fmt: skip


def _resultant(pair, surface: str) -> np.ndarray:
    return pair.nodal_forces()[surface][1].sum(axis=0)


def _pair_summary(rep: dict) -> dict:
    return {"force_N": rep["force_magnitude_N"], "area_mm2": rep["area_mm2"], "peak_MPa": rep["peak_MPa"],
            "mean_MPa": rep["mean_MPa"]}  # fmt: skip
