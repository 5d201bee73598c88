"""Meshes, their sets and surfaces, generators and file I/O."""

from warpknee.geometry.mesh import HexMesh

__all__ = ["HexMesh"]
