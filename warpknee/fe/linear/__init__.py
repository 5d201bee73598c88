"""Linear solvers behind one interface (``LinearSolver``, ``base.py``) and the factory that makes them."""

from warpknee.fe.linear.base import LinearSolver, LinearStats
from warpknee.fe.linear.direct import DirectSolver
from warpknee.fe.linear.pcg import PCGSolver

__all__ = ["LinearSolver", "LinearStats", "make_linear_solver"]


def make_linear_solver(name: str, **options) -> LinearSolver:
    """Factory: 'pcg' (with preconditioner='block-jacobi' | 'amg') or 'direct'."""
    name = name.lower()
    if name == "pcg":
        return PCGSolver(**options)
    if name == "direct":
        return DirectSolver(**options)
    raise ValueError(f"unknown linear solver {name!r} (expected 'pcg' or 'direct')")
