"""Solid material models (METHOD section 4.3). Moduli in MPa.

``E`` may be a scalar or one value per element of the part, so a modulus can vary with depth.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np


def _check(name: str, e, nu: float) -> None:
    e_arr = np.asarray(e, dtype=float)
    if not np.all(np.isfinite(e_arr)) or np.any(e_arr <= 0):
        raise ValueError(f"{name}: Young's modulus E must be positive and finite, got {e!r}")
    if not (-1.0 < nu < 0.5):
        raise ValueError(f"{name}: Poisson's ratio nu must lie in (-1, 0.5), got {nu!r}")


@dataclass(frozen=True)
class Material:
    """Isotropic hyperelastic solid defined by small-strain E (MPa) and nu."""

    E: float | np.ndarray
    nu: float
    kind: ClassVar[str] = "abstract"

    def __post_init__(self) -> None:
        _check(self.kind, self.E, self.nu)

    @property
    def mu(self):
        """Shear modulus E / (2 (1 + nu)) in MPa."""
        return np.asarray(self.E, dtype=float) / (2.0 * (1.0 + self.nu))

    @property
    def lame_lambda(self):
        """Lame's first parameter E nu / ((1 + nu)(1 - 2 nu)) in MPa."""
        return np.asarray(self.E, dtype=float) * self.nu / ((1.0 + self.nu) * (1.0 - 2.0 * self.nu))

    @property
    def bulk(self):
        """Bulk modulus K = E / (3 (1 - 2 nu)) in MPa."""
        return np.asarray(self.E, dtype=float) / (3.0 * (1.0 - 2.0 * self.nu))


@dataclass(frozen=True)
class NeoHookean(Material):
    """Compressible neo-Hookean: W = mu/2 (I1 - 3) - mu ln J + lambda/2 (ln J)^2."""

    kind: ClassVar[str] = "neo-hookean"


@dataclass(frozen=True)
class Ogden(Material):
    """Compressible one-term Ogden (Abaqus form).

    W = 2 mu / alpha^2 (sum lambda_bar_i^alpha - 3) + (J - 1)^2 / D1, D1 = 2 / K.
    """

    alpha: float = 2.0
    kind: ClassVar[str] = "ogden"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not np.isfinite(self.alpha) or self.alpha == 0.0:
            raise ValueError(f"ogden: alpha must be a finite non-zero number, got {self.alpha!r}")
