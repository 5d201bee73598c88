"""The knee solve's options (``[knee_run]`` of a configuration file): device, linear solver,
tolerances, contact and the loads that seat the joint. Shared by the passive studies and the
stance instants."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

LINEAR_SOLVERS = ("direct", "pcg")
ORDERINGS = ("auto", "nested-dissection", "MMD_AT_PLUS_A", "MMD_ATA", "COLAMD", "NATURAL")
DIRECT_BACKENDS = ("auto", "pardiso", "superlu")
PRECISIONS = ("auto", "mixed", "double")


@dataclass
class KneeRunOptions:
    """Solver settings of a knee solve (forces N, lengths mm)."""

    device: str = "cpu"  # Warp device: "cpu" or "cuda:0"
    linear: str = field(default="direct", metadata={"choices": LINEAR_SOLVERS})  # the linear solver: "direct" or "pcg"
    # the direct solver's fill-reducing ordering: "auto" is nested dissection on large tangents,
    # minimum degree on small ones; or a SuperLU permc_spec
    ordering: str = field(default="auto", metadata={"choices": ORDERINGS})
    # the direct solver's library: "auto" is MKL's PARDISO on large tangents where installed, else SuperLU
    direct_backend: str = field(default="auto", metadata={"choices": DIRECT_BACKENDS})
    # PARDISO's factor: "mixed" (float32, each answer refined in float64 to 1e-10), "double", or
    # "auto": mixed from 100,000 unknowns (the refined knee), double below
    direct_precision: str = field(default="auto", metadata={"choices": PRECISIONS})
    # PARDISO's answers the same bit for bit from the same tangent (MKL's conditional numerical
    # reproducibility); false: a fifth faster factorisations whose last digits vary from run to run
    direct_reproducible: bool = True
    # converged when the free residual is below atol (N) or rtol of the largest load or reaction;
    # the residual stalls near 1e-5 because the tangent leaves out the sliding overlaps' motion
    rtol: float = field(default=5e-5, metadata={"range": (0.0, 1.0)})
    atol: float = field(default=5e-3, metadata={"range": (0.0, math.inf)})  # N, with rtol above
    # tolerance of the increments before a step's last (relative to the load; 0: rtol throughout):
    # the path needs less accuracy than the end point
    path_rtol: float = field(default=1e-3, metadata={"range": (0.0, 1.0)})
    max_iterations: int = 30  # Newton iterations per increment before it is cut back
    # an increment whose residual has not fallen 10 % in this many iterations is cut back at once (0: never)
    stall_iterations: int = 8
    krylov_vectors: int = 8  # Newton-Krylov correction of slow iterations (0: off)
    # GMRES iterations a Newton iteration may take on its tangent preconditioned by the last
    # factorisation before it factorises afresh (0: a factorisation every Newton iteration)
    factor_reuse_iterations: int = 0
    gap_tolerance: float = 0.01  # mm of penetration the augmented Lagrangian accepts
    # slave boundary nodes without constraints of their own take their neighbours' (mortar contact)
    merge_boundary: bool = True
    # the mortar tangent includes the overlaps' motion, without which Newton's direction is far off under load
    overlap_tangent: bool = True
    # share of the hexahedra's volumetric potential on the element's mean dilatation, the rest on
    # the Gauss points (1: locking-free; 0.9 keeps a Gauss point from collapsing under a point contact)
    mean_dilatation: float = field(default=0.9, metadata={"range": (0.0, 1.0)})
    augment_each_increment: bool = False  # augmented-Lagrangian rounds after every increment, not only the last
    # weak grounded springs on the free bodies (N/mm, N mm/rad) that hold a body whose contacts are still open
    stabilization: tuple[float, float] = (2.0, 500.0)
    quadriceps_tone_N: float = 20.0  # along the femoral axis on the patella, keeps it seated
    preload_N: float = 20.0  # axial, closes the joint before the ligaments are prestrained
