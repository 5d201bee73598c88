"""Direct sparse solver on the host (SuperLU through scipy): the reference."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse.linalg as spla
import warp as wp

from ..matrix import BlockMatrix
from .base import LinearSolver, LinearStats


class DirectSolver(LinearSolver):
    """LU factorisation with a fill-reducing ordering for symmetric patterns."""

    name = "direct"

    def __init__(self, ordering: str = "MMD_AT_PLUS_A") -> None:
        self.ordering = ordering
        self._lu = None
        self._a = None

    def setup(self, matrix: BlockMatrix, near_null=None, reuse: bool = False) -> None:
        self._a = matrix.to_scipy().tocsc()
        self._lu = spla.splu(self._a, permc_spec=self.ordering)

    def solve(self, b: wp.array, x: wp.array) -> LinearStats:
        t0 = time.perf_counter()
        rhs = b.numpy().reshape(-1)
        sol = self._lu.solve(rhs)
        res = np.linalg.norm(self._a @ sol - rhs) / max(np.linalg.norm(rhs), 1e-300)
        x.assign(sol.reshape(-1, 3))
        return LinearStats(1, float(res), time.perf_counter() - t0)
