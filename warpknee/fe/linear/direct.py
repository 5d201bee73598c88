"""Direct sparse solver on the host: MKL's PARDISO where installed, else SuperLU through scipy."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse.linalg as spla
import warp as wp

from warpknee.fe.linear import ordering, pardiso
from warpknee.fe.linear.base import LinearSolver, LinearStats
from warpknee.fe.matrix import BlockMatrix

BACKENDS = ("auto", "pardiso", "superlu")
PRECISIONS = ("auto", "mixed", "double")


class DirectSolver(LinearSolver):
    """LU (or LDL^T) factorisation with a fill-reducing ordering; docs/numerics.md has the
    measurements behind each choice.

    ``backend``: "pardiso" (MKL's multithreaded supernodal solver, ``pardiso.py``: a symmetric
    tangent as symmetric indefinite from its upper triangle, any other as non-symmetric, on a
    pattern kept while it can be, ``pardiso.StablePattern``), "superlu" (scipy's, below), or
    "auto" (the default): PARDISO from ``pardiso_dofs`` unknowns on where MKL is installed,
    SuperLU below, where PARDISO's analyses (the contact's pattern changes) and its
    reproducible mode cost more than it saves. ``reproducible``: PARDISO's answers repeated
    bit for bit (``pardiso.Pardiso``). A matrix that is not
    symmetric to ``symmetric_tolerance`` of its largest entry goes to PARDISO's non-symmetric
    type. Either backend's answer is checked, and a failure or a residual above
    ``check_residual`` falls back to SuperLU with partial pivoting.

    ``precision`` (PARDISO): "mixed" factorises in single precision, about half the time of
    double, and refines each answer in double precision against the matrix itself,
    x += F^-1 (b - A x), until the residual is below ``refine_tolerance`` of the right-hand
    side's; "double" factorises in double precision; "auto" (the default) is mixed from
    ``mixed_dofs`` unknowns on (the refined knee), double below (on the simplified knee the
    refined answers, equal to 1e-10, took a stance instant along a path a third longer). A
    matrix whose refinement stalls (a residual that does not halve in a step) is factorised
    again in double precision, which is then used for the solver's later factorisations too. SuperLU is always double.

    SuperLU: the tangents this project assembles are symmetric (the rigid bodies eliminated by
    master-slave, the moment terms symmetrised), so by default SuperLU runs in its symmetric
    mode: a symmetric ordering and threshold pivoting that keeps the diagonal pivot unless it
    is below ``diag_pivot_thresh`` times the largest in its column (partial pivoting would
    throw the symmetric ordering's fill savings away). A non-symmetric tangent is factorised
    exactly as well. If the symmetric-mode factorisation fails (an exactly zero pivot) or its
    answer's residual exceeds ``check_residual``, the matrix is factorised again with COLAMD
    and partial pivoting. Slots of the block pattern that are zero now (contact cells that may
    open later, Dirichlet rows) are dropped before factorising, since SuperLU would fill them.

    ``ordering``: "nested-dissection" (METIS on the graph of the 3x3 blocks, ``ordering.py``;
    SuperLU's minimum degree on A^T + A where pymetis is not installed), one of SuperLU's own
    (``permc_spec``: "MMD_AT_PLUS_A", "COLAMD", ...), or "auto" (the default): nested
    dissection from ``nested_dissection_dofs`` unknowns on (less fill on large 3-D meshes),
    minimum degree below. The nested dissection is computed for each factorisation, from the
    matrix's nonzero blocks (``_order``).
    """

    name = "direct"

    def __init__(
        self,
        ordering: str = "auto",
        diag_pivot_thresh: float = 0.01,
        symmetric: bool = True,
        check_residual: float = 1e-6,
        nested_dissection_dofs: int = 100_000,
        backend: str = "auto",
        symmetric_tolerance: float = 1e-10,
        pardiso_dofs: int = 100_000,
        precision: str = "auto",
        mixed_dofs: int = 100_000,
        reproducible: bool = True,
        refine_tolerance: float = 1e-10,
        refine_steps: int = 10,
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"unknown direct-solver backend {backend!r} (expected one of {', '.join(BACKENDS)})")
        if precision not in PRECISIONS:
            raise ValueError(f"unknown direct-solver precision {precision!r} (expected one of {', '.join(PRECISIONS)})")
        if backend == "pardiso" and not pardiso.available():
            raise RuntimeError("backend 'pardiso' asked for, but MKL is not installed: pip install mkl")
        self.requested_backend = backend
        self.pardiso_dofs = pardiso_dofs
        self.backend = "superlu"  # the one the last matrix went to (``backend_for``)
        self.symmetric_tolerance = symmetric_tolerance
        self._pardiso: pardiso.Pardiso | None = None
        self._pattern = pardiso.StablePattern()
        self.ordering = ordering
        self.nested_dissection_dofs = nested_dissection_dofs
        self.diag_pivot_thresh = diag_pivot_thresh
        self.symmetric = symmetric
        self.check_residual = check_residual
        self._lu = None
        self._a = None
        self._perm = None  # the nested-dissection permutation of the dofs, if used
        self._factored_perm = None  # the permutation the factorisation was made in
        self.fallbacks = 0  # factorisations redone with COLAMD and partial pivoting
        self.factorisations = 0
        self.factor_seconds = 0.0  # spent factorising, all factorisations
        self.last_fill = 0  # entries of L + U in the last factorisation
        self.precision = precision
        self.mixed_dofs = mixed_dofs
        self.reproducible = reproducible
        self.refine_tolerance = refine_tolerance
        self.refine_steps = refine_steps
        self.refinement_solves = 0  # solves with the single-precision factor beyond each answer's first
        self.precision_fallbacks = 0  # matrices factorised again in double precision (refinement stalled)

    def backend_for(self, dofs: int) -> str:
        """The library a matrix of ``dofs`` unknowns is factorised with."""
        if self.requested_backend != "auto":
            return self.requested_backend
        return "pardiso" if dofs >= self.pardiso_dofs and pardiso.available() else "superlu"

    def setup(self, matrix: BlockMatrix, near_null=None, reuse: bool = False) -> None:
        self.backend = self.backend_for(matrix.shape[0])
        if self.backend == "pardiso":
            # its pattern is read from the blocks (pardiso.StablePattern): a scalar CSC copy
            # costs a large share of a factorisation on the refined knee
            self._a = matrix.to_scipy_bsr()
        else:
            self._a = matrix.to_scipy_csc()
            self._a.eliminate_zeros()  # PARDISO's pattern keeps them where it can (pardiso.StablePattern)
        self._factor()

    def _order(self) -> None:
        """The nested-dissection permutation of the matrix to factorise, from its nonzero
        blocks. The block pattern's slots that are zero now (contact cells that are open)
        would join the bones' cartilage layers across the joint and spoil the separators (a
        third more fill on the refined knee). Ordering costs a small share of a factorisation."""
        nested = self.ordering == "nested-dissection" or (
            self.ordering == "auto" and self._a.shape[0] >= self.nested_dissection_dofs
        )
        if not nested:
            self._perm = None
            return

        # through the module, so that a missing pymetis (or a test standing in for one) is seen
        self._perm = ordering.nested_dissection(self._a) if ordering.metis_available() else None

    def is_symmetric(self) -> bool:
        """Whether the matrix to factorise equals its transpose to ``symmetric_tolerance`` of
        its largest entry."""
        return self._pattern.is_symmetric(self._a, self.symmetric_tolerance)

    def _factor(self) -> None:
        self._robust = False
        self.factorisations += 1
        if self.backend == "pardiso":
            self._factor_pardiso()
            return
        self._order()
        if self._perm is not None:
            # the matrix permuted symmetrically; SuperLU keeps that order and its diagonal pivots
            a, spec = self._a[self._perm][:, self._perm].tocsc(), "NATURAL"
        else:
            a, spec = self._a, "MMD_AT_PLUS_A" if self.ordering in ("nested-dissection", "auto") else self.ordering
        self._factored_perm = self._perm
        t0 = time.perf_counter()
        try:
            self._lu = spla.splu(
                a, permc_spec=spec, diag_pivot_thresh=self.diag_pivot_thresh, options={"SymmetricMode": self.symmetric}
            )
        except RuntimeError:  # "Factor is exactly singular"
            self._factor_robustly()
        self.factor_seconds += time.perf_counter() - t0
        self.last_fill = int(self._lu.L.nnz + self._lu.U.nnz)

    def _factor_pardiso(self, precision: str | None = None) -> None:
        """PARDISO's factorisation of the matrix, in ``precision`` ("single" or "double"; default
        the one ``precision`` of the solver asks for)."""
        t0 = time.perf_counter()
        self._lu = None
        # after a stalled refinement the factor stays float64: the next tangents are much like
        # this one, and switching back would redo the analysis and a wasted float32 factor each time
        mixed = self.precision == "mixed" or (self.precision == "auto" and self._a.shape[0] >= self.mixed_dofs)
        mixed = mixed and self.precision_fallbacks == 0
        precision = precision or ("single" if mixed else "double")
        if self._pardiso is None or self._pardiso.precision != precision:
            # a new handle: its analysis is redone
            if self._pardiso is not None:
                self._pardiso.release()
            self._pardiso = pardiso.Pardiso(precision, self.reproducible)
        try:
            self._pardiso.factor(*self._pattern.matrix(self._a, self.symmetric and self.is_symmetric()))
            self.last_fill = self._pardiso.fill
        except pardiso.PardisoError:
            self._factor_robustly()
            self.last_fill = int(self._lu.L.nnz + self._lu.U.nnz)
        self.factor_seconds += time.perf_counter() - t0

    def _factor_robustly(self) -> None:
        self.fallbacks += 1
        self._robust = True
        self._factored_perm = None
        a = self._a
        if self.backend == "pardiso":  # its copy keeps the zero slots, which SuperLU would fill in
            a = a.tocsc(copy=True)
            a.eliminate_zeros()
        self._lu = spla.splu(a, permc_spec="COLAMD")

    def _lu_solve(self, rhs: np.ndarray) -> np.ndarray:
        """The factorised matrix's inverse applied to ``rhs`` (in the original dof order)."""
        if self._lu is None:  # PARDISO's factorisation
            if self._pardiso.precision == "single":
                return self._refined_solve(rhs)
            return self._pardiso.solve(rhs)
        perm = self._factored_perm
        if perm is None:
            return self._lu.solve(rhs)
        x = np.empty_like(rhs)
        x[perm] = self._lu.solve(rhs[perm])
        return x

    def _refined_solve(self, rhs: np.ndarray) -> np.ndarray:
        """The single-precision factor's answer refined in double precision against the matrix:
        until the residual is below ``refine_tolerance`` of ``rhs``. Where a step fails to halve
        the residual (or ``refine_steps`` are spent), the matrix is factorised again in double
        precision and solved directly."""
        a, solve = self._a, self._pardiso.solve
        scale = max(float(np.linalg.norm(rhs)), 1e-300)
        x = solve(rhs)
        r = rhs - a @ x
        last = float(np.linalg.norm(r))
        for _ in range(self.refine_steps):
            if last <= self.refine_tolerance * scale:
                return x
            x = x + solve(r)
            self.refinement_solves += 1
            r = rhs - a @ x
            now = float(np.linalg.norm(r))
            if not now <= 0.5 * last:
                break
            last = now
        if last <= self.refine_tolerance * scale:
            return x
        self.precision_fallbacks += 1
        self._factor_pardiso("double")  # counted in factor_seconds
        return self._pardiso.solve(rhs)

    def solve(self, b: wp.array, x: wp.array) -> LinearStats:
        t0 = time.perf_counter()
        rhs = b.numpy().reshape(-1)
        sol = self._lu_solve(rhs)
        res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        if not (res <= self.check_residual) and not self._robust:
            # small diagonal pivots kept by the threshold lost accuracy: pivot fully instead
            self._factor_robustly()
            sol = self._lu_solve(rhs)
            res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        x.assign(sol.reshape(-1, 3))
        return LinearStats(1, float(res), time.perf_counter() - t0)
