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
    mode: minimum degree on A^T + A, and threshold pivoting that keeps the diagonal pivot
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
    """

    name = "direct"

    def __init__(self, ordering: str = "MMD_AT_PLUS_A", diag_pivot_thresh: float = 0.01,
                 symmetric: bool = True, check_residual: float = 1e-6) -> None:  # fmt: skip
        self.ordering = ordering
        self.diag_pivot_thresh = diag_pivot_thresh
        self.symmetric = symmetric
        self.check_residual = check_residual
        self._lu = None
        self._a = None
        self.fallbacks = 0  # factorisations redone with COLAMD and partial pivoting

    def setup(self, matrix: BlockMatrix, near_null=None, reuse: bool = False) -> None:
        self._a = matrix.to_scipy().tocsc()
        self._a.eliminate_zeros()
        self._robust = False
        try:
            self._lu = spla.splu(self._a, permc_spec=self.ordering, diag_pivot_thresh=self.diag_pivot_thresh,
                                 options={"SymmetricMode": self.symmetric})  # fmt: skip
        except RuntimeError:  # "Factor is exactly singular"
            self._factor_robustly()

    def _factor_robustly(self) -> None:
        self.fallbacks += 1
        self._robust = True
        self._lu = spla.splu(self._a, permc_spec="COLAMD")

    def solve(self, b: wp.array, x: wp.array) -> LinearStats:
        t0 = time.perf_counter()
        rhs = b.numpy().reshape(-1)
        sol = self._lu.solve(rhs)
        res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        if not (res <= self.check_residual) and not self._robust:
            # small diagonal pivots kept by the threshold lost accuracy: pivot fully instead
            self._factor_robustly()
            sol = self._lu.solve(rhs)
            res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        x.assign(sol.reshape(-1, 3))
        return LinearStats(1, float(res), time.perf_counter() - t0)
