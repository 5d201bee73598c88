"""Model description as dataclasses: what is simulated, with no numerics."""

from warpknee.model.materials import Material, NeoHookean, Ogden

__all__ = ["Material", "NeoHookean", "Ogden"]
