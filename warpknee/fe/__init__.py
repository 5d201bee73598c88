"""Finite-element machinery: assembly, constraints, Newton, linear solvers."""
