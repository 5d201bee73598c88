"""Ligament and tendon bundles (METHOD section 4.5). Forces in N, lengths in mm."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BodyPoint:
    """A point fixed to a body, given in global (reference-pose) coordinates, mm."""

    body: str
    position: tuple[float, float, float]


@dataclass(frozen=True)
class LigamentBundle:
    """Tension-only bundle of ``len(strands)`` parallel strands sharing the stiffness k.

    k is the whole bundle's stiffness in N per unit strain; each strand's slack length is
    L0 = Lref / (1 + reference_strain), Lref its length at the reference pose.
    """

    name: str
    strands: tuple[tuple[BodyPoint, BodyPoint], ...]
    stiffness: float
    reference_strain: float = 0.0
    transition_strain: float = 0.06
    area_mm2: float | None = None

    def __post_init__(self) -> None:
        if not self.strands:
            raise ValueError(f"ligament {self.name}: needs at least one strand")
        if not (np.isfinite(self.stiffness) and self.stiffness > 0):
            raise ValueError(f"ligament {self.name}: stiffness must be positive, got {self.stiffness!r}")
        if not (np.isfinite(self.transition_strain) and self.transition_strain > 0):
            raise ValueError(
                f"ligament {self.name}: transition_strain must be positive, got {self.transition_strain!r}"
            )
        if not -1.0 < self.reference_strain < 1.0:
            raise ValueError(
                f"ligament {self.name}: reference_strain must lie in (-1, 1), got {self.reference_strain!r}"
            )

    @property
    def strand_stiffness(self) -> float:
        return self.stiffness / len(self.strands)


def blankevoort_force(eps, k: float, e_t: float = 0.06):
    """The ligament law in numpy (for reports and tests): force (N) at strain ``eps``."""
    eps = np.asarray(eps, dtype=float)
    return np.where(eps <= 0, 0.0, np.where(eps <= e_t, k * eps**2 / (2 * e_t), k * (eps - e_t / 2)))
