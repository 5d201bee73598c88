"""The knee solve's options: solver, contact, continuation and loading settings shared by the passive studies and the stance instants."""

from __future__ import annotations

from dataclasses import dataclass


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
