"""The knee's solve engine: its FE problem built from a ``Knee``, the loads of the passive studies
and the stance instants, each solve logged, and the state kept and restored (METHOD 4.1, 6)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from warpknee.fe.contact import ContactOptions
from warpknee.fe.linear import make_linear_solver
from warpknee.fe.newton import NewtonOptions, NewtonSolver, StepStats
from warpknee.knee.continuation import Continuation
from warpknee.knee.measure import KneeMeasures
from warpknee.knee.model import Knee
from warpknee.knee.options import KneeRunOptions
from warpknee.store.state import arrays_state, state_arrays


@dataclass
class KneeRun(Continuation, KneeMeasures):
    """The knee's FE problem under load: its solver, the rotations held and the log of every solve.
    Continuation strategies (``Continuation``) and read-outs (``KneeMeasures``) are its methods too."""

    knee: Knee
    layout: object
    solver: NewtonSolver
    options: KneeRunOptions
    log: list[dict] = field(default_factory=list)
    held_rotations: tuple[int, ...] = (0,)
    # told, in words, when a solve takes another way (load control failed: kept or traversed)
    progress: Callable[[str], None] | None = None
    # told of every FE solve as it is logged (its log entry): long runs' progress
    on_solve: Callable[[dict], None] | None = None

    @classmethod
    def start(
        cls, knee: Knee, options: KneeRunOptions, held_rotations: tuple[int, ...] = (0,), points: list | None = None
    ) -> KneeRun:
        """Femur fixed; the tibia's JCS angles ``held_rotations`` (0 flexion, 1 adduction, 2
        internal rotation) held or prescribed, its other angles and its translations free; the
        patella free. ``points``: extra body points (muscle insertions)."""
        held = ([], list(held_rotations))
        free_angles = [i for i in range(3) if i not in held_rotations]
        # only the free angles of the tibia need the weak stabilising spring
        stab = {
            "tibia": options.stabilization if free_angles else (options.stabilization[0], 0.0),
            "patella": options.stabilization,
        }
        contact = ContactOptions(
            gap_tolerance=options.gap_tolerance,
            merge_boundary=options.merge_boundary,
            overlap_tangent=options.overlap_tangent,
        )
        layout = knee.build(
            options.device,
            body_fixed={"tibia": held},
            contact=contact,
            points=points,
            stabilization=stab,
            mean_dilatation=options.mean_dilatation,
        )
        prob = layout.problem
        solver = NewtonSolver(
            prob,
            make_linear_solver(options.linear, **_linear_options(options)),
            NewtonOptions(
                rtol=options.rtol,
                atol=options.atol,
                max_iterations=options.max_iterations,
                krylov_vectors=options.krylov_vectors,
                factor_reuse_iterations=options.factor_reuse_iterations,
                stall_iterations=options.stall_iterations,
                augment_each_increment=options.augment_each_increment,
                path_rtol=options.path_rtol or None,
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
        self.log.append(
            {
                "step": name,
                "newton_iterations": stats.newton_iterations,
                "linear_iterations": stats.linear_iterations,
                "augmentations": stats.augmentations,
                "cutbacks": stats.cutbacks,
                "augmentation_failures": stats.augmentation_failures,
                "failed_newton_iterations": stats.failed_iterations,
                "factor_seconds": stats.setup_seconds,
                "linear_solve_seconds": stats.linear_seconds,
                "seconds": time.perf_counter() - t0,
            }
        )
        self._solved()
        return stats

    def _solved(self) -> None:
        if self.on_solve is not None:
            self.on_solve(self.log[-1])

    def _tell(self, text: str) -> None:
        if self.progress is not None:
            self.progress(text)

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


def _linear_options(options: KneeRunOptions) -> dict:
    if options.linear == "direct":
        return {
            "ordering": options.ordering,
            "backend": options.direct_backend,
            "precision": options.direct_precision,
            "reproducible": options.direct_reproducible,
        }
    return {}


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
