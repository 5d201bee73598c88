"""Linear solvers behind one interface (see :mod:`warpknee.fe.linear.base`)."""

from .base import LinearSolver, LinearStats, make_linear_solver

__all__ = ["LinearSolver", "LinearStats", "make_linear_solver"]
