"""The linear-solver interface used by Newton."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from warpknee.fe.matrix import BlockMatrix


@dataclass
class LinearStats:
    """Outcome of one linear solve."""

    iterations: int
    relative_residual: float
    seconds: float
    converged: bool = True


class LinearSolver:
    """Solve A x = b for a symmetric positive definite BlockMatrix.

    ``setup`` is called after every new matrix; ``reuse`` tells the solver it may keep the
    expensive part of its previous set-up (preconditioner hierarchy, ordering).
    """

    name = "abstract"

    def setup(self, matrix: BlockMatrix, near_null: object | None = None, reuse: bool = False) -> None:
        raise NotImplementedError

    def solve(self, b: wp.array, x: wp.array) -> LinearStats:
        raise NotImplementedError
