"""Meshes, their sets and surfaces, generators and file I/O."""

from .mesh import HexMesh

__all__ = ["HexMesh"]
