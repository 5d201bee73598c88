"""Direct sparse solver on the host (SuperLU through scipy): the reference."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse.linalg as spla
import warp as wp

from ..matrix import BlockMatrix
from .base import LinearSolver, LinearStats


class DirectSolver(LinearSolver):
    """LU factorisation with a fill-reducing ordering.

    The tangents this project assembles are symmetric (the rigid bodies are eliminated by
    master-slave, the moment terms symmetrised), so by default SuperLU runs in its symmetric
    mode: a symmetric ordering (below), and threshold pivoting that keeps the diagonal pivot
    unless it is below ``diag_pivot_thresh`` times the largest in its column. Partial pivoting
    (threshold 1) throws away the symmetric ordering's benefit: on the simplified knee's
    tangent (30,147 dofs) it fills L + U with 25.7 million entries and takes 5.9 s, COLAMD
    with partial pivoting 18.8 million and 2.6 s, the symmetric mode 5.1 million and 0.32 s
    (scipy 1.17, one core). The mode only chooses the ordering and prefers diagonal pivots, so
    a non-symmetric tangent (follower pressures, fixed body moments) is factorised exactly as
    well. If the symmetric-mode factorisation fails (an exactly zero pivot)
    or its answer's residual exceeds ``check_residual``, the matrix is factorised again with
    COLAMD and partial pivoting.

    The block pattern holds slots that are zero now (contact cells that may open later, the
    Dirichlet rows): they are dropped before factorising, since SuperLU would fill them in.

    ``reuse_factorization``: a new matrix is not factorised at once. Its systems are solved by
    GMRES preconditioned with the last factorisation (of a tangent a Newton iteration or a few
    before), to ``reuse_tolerance`` in at most ``reuse_max_iterations`` iterations; only where
    that fails is the new matrix factorised. Each GMRES iteration costs one pair of triangular
    solves and a product with the matrix, against a factorisation that on the refined knee's
    tangent (213,012 dofs) takes 27 s and 85 % of a Newton iteration. The answers are as
    accurate as the tolerance, so Newton's convergence is unchanged.

    ``ordering``: "nested-dissection" (METIS on the graph of the 3x3 blocks, ``ordering.py``;
    SuperLU's minimum degree on A^T + A where pymetis is not installed), one of SuperLU's own
    (``permc_spec``: "MMD_AT_PLUS_A", "COLAMD", ...), or "auto" (the default): nested
    dissection from ``nested_dissection_dofs`` unknowns on, minimum degree below. Measured
    (``warpknee bench ordering``): on the refined knee's tangent (213,012 dofs) nested
    dissection factorises 2.9 times faster, on the simplified knee's (30,147) minimum degree is
    1.2 times faster. The nested dissection is computed for each factorisation, from the
    matrix's nonzero blocks (``_order``).
    """

    name = "direct"

    def __init__(self, ordering: str = "auto", diag_pivot_thresh: float = 0.01,
                 symmetric: bool = True, check_residual: float = 1e-6, reuse_factorization: bool = False,
                 reuse_max_iterations: int = 20, reuse_tolerance: float = 1e-10,
                 nested_dissection_dofs: int = 100_000) -> None:  # fmt: skip
        self.ordering = ordering
        self.nested_dissection_dofs = nested_dissection_dofs
        self.diag_pivot_thresh = diag_pivot_thresh
        self.symmetric = symmetric
        self.check_residual = check_residual
        self.reuse_factorization = reuse_factorization
        self.reuse_max_iterations = reuse_max_iterations
        self.reuse_tolerance = reuse_tolerance
        self._lu = None
        self._a = None
        self._perm = None  # the nested-dissection permutation of the dofs, if used
        self._factored_perm = None  # the permutation the factorisation was made in
        self._stale = False  # the factorisation is of an earlier matrix than _a
        # the last solve on it took over half the iterations allowed: factorise the next matrix
        self._slow = False
        self.fallbacks = 0  # factorisations redone with COLAMD and partial pivoting
        self.factorisations = 0
        self.factor_seconds = 0.0  # spent factorising, all factorisations
        self.last_fill = 0  # entries of L + U in the last factorisation
        self.reused_solves = 0  # solves by GMRES on an earlier factorisation

    def setup(self, matrix: BlockMatrix, near_null=None, reuse: bool = False) -> None:
        self._a = matrix.to_scipy().tocsc()
        self._a.eliminate_zeros()
        if (self.reuse_factorization and self._lu is not None and self._lu.shape == self._a.shape
                and not self._slow):  # fmt: skip
            self._stale = True
            return
        self._factor()

    def _order(self) -> None:
        """The nested-dissection permutation of the matrix to factorise, from its nonzero
        blocks. The block pattern's slots that are zero now (contact cells that are open)
        would join the bones' cartilage layers across the joint and spoil the separators: with
        them, the refined knee's first tangent filled 182 million entries, without them 133
        million. Ordering costs 1.5 s there, against 23 s for the factorisation."""
        nested = self.ordering == "nested-dissection" or (
            self.ordering == "auto" and self._a.shape[0] >= self.nested_dissection_dofs
        )
        if not nested:
            self._perm = None
            return
        from .ordering import metis_available, nested_dissection

        self._perm = nested_dissection(self._a) if metis_available() else None

    def _factor(self) -> None:
        self._robust, self._stale, self._slow = False, False, False
        self.factorisations += 1
        self._order()
        if self._perm is not None:
            # the matrix permuted symmetrically; SuperLU keeps that order and its diagonal pivots
            a, spec = self._a[self._perm][:, self._perm].tocsc(), "NATURAL"
        else:
            a, spec = self._a, "MMD_AT_PLUS_A" if self.ordering in ("nested-dissection", "auto") else self.ordering
        self._factored_perm = self._perm
        t0 = time.perf_counter()
        try:
            self._lu = spla.splu(a, permc_spec=spec, diag_pivot_thresh=self.diag_pivot_thresh,
                                 options={"SymmetricMode": self.symmetric})  # fmt: skip
        except RuntimeError:  # "Factor is exactly singular"
            self._factor_robustly()
        self.factor_seconds += time.perf_counter() - t0
        self.last_fill = int(self._lu.L.nnz + self._lu.U.nnz)

    def _factor_robustly(self) -> None:
        self.fallbacks += 1
        self._robust = True
        self._factored_perm = None
        self._lu = spla.splu(self._a, permc_spec="COLAMD")

    def _lu_solve(self, rhs: np.ndarray) -> np.ndarray:
        """The factorised matrix's inverse applied to ``rhs`` (in the original dof order)."""
        perm = self._factored_perm
        if perm is None:
            return self._lu.solve(rhs)
        x = np.empty_like(rhs)
        x[perm] = self._lu.solve(rhs[perm])
        return x

    def _solve_on_earlier_factors(self, rhs: np.ndarray) -> tuple[np.ndarray | None, int]:
        """GMRES on the current matrix, preconditioned by the earlier factorisation; None if it
        does not reach ``reuse_tolerance`` within ``reuse_max_iterations``."""
        n = self._a.shape[0]
        precondition = spla.LinearOperator((n, n), matvec=self._lu_solve, dtype=float)
        count = [0]

        def tally(_):
            count[0] += 1

        sol, _ = spla.gmres(self._a, rhs, x0=self._lu_solve(rhs), rtol=self.reuse_tolerance, atol=0.0,
                               restart=self.reuse_max_iterations, maxiter=1, M=precondition, callback=tally,
                               callback_type="pr_norm")  # fmt: skip
        # scipy's own flag compares the true residual with the tolerance that its inner loop
        # met on the preconditioned one: judge the true residual here, with a factor of slack
        res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        if not (np.all(np.isfinite(sol)) and res <= 10.0 * self.reuse_tolerance):
            return None, count[0]
        return sol, count[0]

    def precondition(self, b: wp.array, x: wp.array) -> LinearStats:
        """x = the factorised matrix's inverse applied to b: the current matrix's, or with
        ``reuse_factorization`` an earlier one's (a fixed preconditioner for Newton-Krylov)."""
        if self._lu is None:
            return self.solve(b, x)
        t0 = time.perf_counter()
        x.assign(self._lu_solve(b.numpy().reshape(-1)).reshape(-1, 3))
        return LinearStats(1, float("nan"), time.perf_counter() - t0)

    def solve(self, b: wp.array, x: wp.array) -> LinearStats:
        t0 = time.perf_counter()
        rhs = b.numpy().reshape(-1)
        iterations = 1
        if self._stale:
            sol, iterations = self._solve_on_earlier_factors(rhs)
            self._slow = self._slow or iterations > self.reuse_max_iterations // 2
            if sol is not None:
                self.reused_solves += 1
                x.assign(sol.reshape(-1, 3))
                res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
                return LinearStats(iterations, float(res), time.perf_counter() - t0)
            self._factor()  # the tangent has moved too far from the factorised one
        sol = self._lu_solve(rhs)
        res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        if not (res <= self.check_residual) and not self._robust:
            # small diagonal pivots kept by the threshold lost accuracy: pivot fully instead
            self._factor_robustly()
            sol = self._lu_solve(rhs)
            res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        x.assign(sol.reshape(-1, 3))
        return LinearStats(iterations, float(res), time.perf_counter() - t0)
