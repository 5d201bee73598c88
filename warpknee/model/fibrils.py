"""Collagen fibril networks (METHOD section 4.4). Moduli in MPa, thicknesses in mm."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class FibrilLaw:
    """sigma = E_L e^2 / (2 e_t) for 0 < e <= e_t, E_L (e - e_t / 2) beyond, 0 in compression."""

    modulus: float = 400.0
    transition_strain: float = 0.03

    def __post_init__(self) -> None:
        if not (np.isfinite(self.modulus) and self.modulus > 0):
            raise ValueError(f"fibril modulus must be positive, got {self.modulus!r}")
        if not (np.isfinite(self.transition_strain) and self.transition_strain > 0):
            raise ValueError(f"fibril transition strain must be positive, got {self.transition_strain!r}")

    def stress(self, e):
        """Numpy version (reports, tests): sigma (MPa) at Green strain e."""
        e = np.asarray(e, dtype=float)
        el, et = self.modulus, self.transition_strain
        return np.where(e <= 0, 0.0, np.where(e <= et, el * e**2 / (2 * et), el * (e - et / 2)))


TYPE_I = FibrilLaw(400.0, 0.03)  # menisci
TYPE_II = FibrilLaw(0.7 * 400.0, 0.03)  # cartilage: 0.7 x type I


@dataclass
class HexFibrils:
    """A fibril family inside hexahedra.

    kind "fixed": along ``directions`` (one unit reference vector per element, or one for all);
    kind "principal": the random network on the principal strain directions (phi / 3 each).
    """

    name: str
    elements: np.ndarray
    kind: str
    volume_fraction: float
    law: FibrilLaw = TYPE_II
    directions: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.elements = np.asarray(self.elements, dtype=np.int32)
        if self.kind not in ("fixed", "principal"):
            raise ValueError(f"fibril family {self.name}: kind must be 'fixed' or 'principal', got {self.kind!r}")
        if not 0.0 < self.volume_fraction < 1.0:
            raise ValueError(f"fibril family {self.name}: volume fraction must lie in (0, 1)")
        if self.kind == "fixed":
            d = np.broadcast_to(np.asarray(self.directions, dtype=float), (len(self.elements), 3)).copy()
            norm = np.linalg.norm(d, axis=1)
            if np.any(norm == 0):
                raise ValueError(f"fibril family {self.name}: zero fibril direction")
            self.directions = d / norm[:, None]
        else:
            self.directions = np.zeros((len(self.elements), 3))


@dataclass
class Membranes:
    """Fibril membranes on quads (node ids of the solid mesh), thickness phi h per quad.

    kind "fixed": fibrils along ``directions`` projected on each quad; kind "uniform": a uniform
    in-plane distribution (the two principal in-plane strains, half the thickness each).
    """

    name: str
    quads: np.ndarray
    kind: str
    thickness: np.ndarray
    law: FibrilLaw = TYPE_II
    directions: np.ndarray | None = None
    zone: str = field(default="")

    def __post_init__(self) -> None:
        self.quads = np.asarray(self.quads, dtype=np.int32).reshape(-1, 4)
        self.thickness = np.broadcast_to(np.asarray(self.thickness, dtype=float), (len(self.quads),)).copy()
        if self.kind not in ("fixed", "uniform"):
            raise ValueError(f"membranes {self.name}: kind must be 'fixed' or 'uniform', got {self.kind!r}")
        if np.any(self.thickness <= 0):
            raise ValueError(f"membranes {self.name}: thickness must be positive")
        if self.kind == "fixed":
            d = np.broadcast_to(np.asarray(self.directions, dtype=float), (len(self.quads), 3)).copy()
            self.directions = d / np.linalg.norm(d, axis=1)[:, None]
        else:
            self.directions = np.zeros((len(self.quads), 3))
