"""Closed-form homogeneous states of the two materials (principal Cauchy stresses, MPa)."""

import numpy as np
from scipy.optimize import brentq

from warpknee.model import NeoHookean, Ogden


def cauchy(material, stretches) -> np.ndarray:
    lam = np.asarray(stretches, dtype=float)
    j = lam.prod()
    mu = float(material.mu)
    if isinstance(material, Ogden):
        a = material.alpha
        m = (j ** (-1.0 / 3.0) * lam) ** a
        tau = 2 * mu / a * (m - m.sum() / 3.0) + j * float(material.bulk) * (j - 1.0)
        return tau / j
    assert isinstance(material, NeoHookean)
    return mu / j * (lam**2 - 1.0) + float(material.lame_lambda) * np.log(j) / j


def uniaxial(material, stretch: float) -> tuple[float, float]:
    """Traction-free sides: (lateral stretch, axial Cauchy stress)."""
    lat = brentq(lambda s: cauchy(material, (stretch, s, s))[1], 0.3, 3.0, xtol=1e-15, rtol=1e-15)
    return lat, float(cauchy(material, (stretch, lat, lat))[0])


def compressed_by_pressure(material, p: float) -> tuple[float, float]:
    """Uniaxial state with axial Cauchy stress -p: (axial, lateral) stretches."""
    axial = brentq(lambda s: uniaxial(material, s)[1] + p, 0.3, 1.0 + 1e-12, xtol=1e-15, rtol=1e-15)
    return axial, uniaxial(material, axial)[0]
