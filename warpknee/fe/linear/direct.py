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

    ``ordering``: "nested-dissection" (METIS on the graph of the 3x3 blocks, ``ordering.py``;
    SuperLU's minimum degree on A^T + A where pymetis is not installed), one of SuperLU's own
    (``permc_spec``: "MMD_AT_PLUS_A", "COLAMD", ...), or "auto" (the default): nested
    dissection from ``nested_dissection_dofs`` unknowns on, minimum degree below. Measured
    (``warpknee bench ordering``): on the refined knee's tangent (213,012 dofs) nested
    dissection factorises 2.9 times faster, on the simplified knee's (30,147) minimum degree is
    1.3 times faster. The nested dissection is computed for each factorisation, from the
    matrix's nonzero blocks (``_order``).
    """

    name = "direct"

    def __init__(self, ordering: str = "auto", diag_pivot_thresh: float = 0.01, symmetric: bool = True,
                 check_residual: float = 1e-6, nested_dissection_dofs: int = 100_000) -> None:  # fmt: skip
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

    def setup(self, matrix: BlockMatrix, near_null=None, reuse: bool = False) -> None:
        self._a = matrix.to_scipy_csc()
        self._a.eliminate_zeros()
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
        self._robust = False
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
