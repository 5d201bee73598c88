"""The linear-solver interface used by Newton."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..matrix import BlockMatrix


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


def make_linear_solver(name: str, **options) -> LinearSolver:
    """Factory: 'pcg' (with preconditioner='block-jacobi' | 'amg') or 'direct'."""
    from .direct import DirectSolver
    from .pcg import PCGSolver

    name = name.lower()
    if name == "pcg":
        return PCGSolver(**options)
    if name == "direct":
        return DirectSolver(**options)
    raise ValueError(f"unknown linear solver {name!r} (expected 'pcg' or 'direct')")
