"""Model description as dataclasses: what is simulated, with no numerics."""

from .materials import Material, NeoHookean, Ogden

__all__ = ["Material", "NeoHookean", "Ogden"]
