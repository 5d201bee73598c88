"""Hexahedron force and tangent against finite differences of the energy and of the force."""

import numpy as np
import pytest
from helpers import UNIT_CUBE, element_local
from warpknee.kernels.materials import MODEL_NEO_HOOKEAN, MODEL_OGDEN

CASES = [
    (MODEL_NEO_HOOKEAN, 0.0),
    (MODEL_OGDEN, 2.0),
    (MODEL_OGDEN, -3.0),
    (MODEL_OGDEN, 7.5),
]


def _fd_tangent(x, u, model, params, md, h=1e-6):
    k = np.zeros((24, 24))
    g = np.zeros(24)
    for j in range(24):
        up, um = u.reshape(24).copy(), u.reshape(24).copy()
        up[j] += h
        um[j] -= h
        fp, _, ep = element_local(x, up.reshape(8, 3), model, params, md)
        fm, _, em = element_local(x, um.reshape(8, 3), model, params, md)
        k[:, j] = (fp - fm) / (2 * h)
        g[j] = (ep - em) / (2 * h)
    return k, g


@pytest.mark.parametrize("model,alpha", CASES)
@pytest.mark.parametrize("mean_dilatation", [True, False, 0.7], ids=["mean-dilatation", "full", "blend-0.7"])
def test_random_state(model, alpha, mean_dilatation, rng):
    x = UNIT_CUBE + 0.1 * rng.standard_normal((8, 3))
    u = 0.2 * rng.standard_normal((8, 3))
    params = (1.3, 40.0, alpha)
    f, k, _ = element_local(x, u, model, params, mean_dilatation)
    k_fd, g_fd = _fd_tangent(x, u, model, params, mean_dilatation)
    assert np.abs(f - g_fd).max() <= 1e-7 * np.abs(f).max()  # force = dE/du
    assert np.abs(k - k_fd).max() <= 1e-7 * np.abs(k).max()
    assert np.abs(k - k.T).max() <= 1e-12 * np.abs(k).max()  # symmetric (PCG-ready)


@pytest.mark.parametrize("alpha", [2.0, -3.0, 7.5])
@pytest.mark.parametrize("state", ["rest", "uniaxial", "equibiaxial"])
def test_ogden_coincident_stretches(alpha, state):
    """The divided differences of the principal-stretch tangent need their limits here."""
    stretch = {"rest": (1.0, 1.0, 1.0), "uniaxial": (1.15, 0.95, 0.95), "equibiaxial": (1.1, 1.1, 0.85)}[state]
    u = UNIT_CUBE @ np.diag(stretch) - UNIT_CUBE
    params = (1.3, 40.0, alpha)
    f, k, _ = element_local(UNIT_CUBE, u, MODEL_OGDEN, params, True)
    k_fd, _ = _fd_tangent(UNIT_CUBE, u, MODEL_OGDEN, params, True)
    assert np.abs(k - k_fd).max() <= 1e-7 * np.abs(k).max()


def test_ogden_alpha2_matches_neo_hookean_shear_response():
    """Ogden (alpha = 2) and neo-Hookean linearise to the same isotropic elasticity at rest.

    Compared with full integration: the mean-dilatation split puts their bulk terms in
    different places (neo-Hookean's -mu ln J stays at the Gauss points).
    """
    mu, kvol = 2.0, 50.0
    _, k_og, _ = element_local(UNIT_CUBE, np.zeros((8, 3)), MODEL_OGDEN, (mu, kvol, 2.0), False)
    # neo-Hookean with the same small-strain bulk modulus: lambda = K - 2 mu / 3
    _, k_nh, _ = element_local(UNIT_CUBE, np.zeros((8, 3)), MODEL_NEO_HOOKEAN, (mu, kvol - 2 * mu / 3, 0.0), False)
    assert np.abs(k_og - k_nh).max() <= 1e-12 * np.abs(k_nh).max()
