"""Direct sparse solver on the host (SuperLU through scipy): the reference."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse.linalg as spla
import warp as wp

from ..matrix import BlockMatrix
from .base import LinearSolver, LinearStats


class DirectSolver(LinearSolver):
    """LU factorisation with a fill-reducing column ordering.

    The block pattern holds slots that are zero now (contact cells that may open later, the
    Dirichlet rows): they are dropped before factorising, since SuperLU would fill them in.
    COLAMD orders the knee's matrices (thin layers, rigid bodies, contact) with a third of the
    fill of minimum degree on A^T + A.
    """

    name = "direct"

    def __init__(self, ordering: str = "COLAMD") -> None:
        self.ordering = ordering
        self._lu = None
        self._a = None

    def setup(self, matrix: BlockMatrix, near_null=None, reuse: bool = False) -> None:
        self._a = matrix.to_scipy().tocsc()
        self._a.eliminate_zeros()
        self._lu = spla.splu(self._a, permc_spec=self.ordering)

    def solve(self, b: wp.array, x: wp.array) -> LinearStats:
        t0 = time.perf_counter()
        rhs = b.numpy().reshape(-1)
        sol = self._lu.solve(rhs)
        res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        x.assign(sol.reshape(-1, 3))
        return LinearStats(1, float(res), time.perf_counter() - t0)
