"""The ``warpknee`` command: one module per command (DESIGN.md, "Layout")."""

from warpknee.cli.main import main

__all__ = ["main"]
