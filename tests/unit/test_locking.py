"""Volumetric locking: a nearly incompressible (nu = 0.49) cantilever under a tip load.

Measured tip deflections (mm) for meshes with n elements through the depth (5n along the beam):

    n                 1       2       4       8
    mean dilatation   0.2531  0.2307  0.2423  0.2467
    full integration  0.0868  0.1397  0.1882  0.2225
"""

import numpy as np
import pytest
from helpers import make_solver

from warpknee.geometry.generators import box_mesh
from warpknee.model import NeoHookean

L, H, LOAD = 10.0, 2.0, 0.01


def tip_deflection(n: int, mean_dilatation: bool | float, nu: float = 0.49) -> float:
    mesh = box_mesh((L, H, H), (5 * n, n, n))
    p = mesh.points
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 0], 0.0)] = True
    solver = make_solver(mesh, NeoHookean(E=10.0, nu=nu), fixed, mean_dilatation=mean_dilatation)
    tip = np.isclose(p[:, 0], L)
    target = solver.problem.zero_loads()
    target.force[tip, 2] = -LOAD / tip.sum()
    solver.run_step("tip load", target)
    return -float(solver.u[tip, 2].mean())


@pytest.fixture(scope="module")
def reference() -> float:
    return tip_deflection(8, True)


def test_mean_dilatation_converges_without_locking(reference):
    d2, d4 = tip_deflection(2, True), tip_deflection(4, True)
    assert abs(d4 - reference) < abs(d2 - reference)
    assert d4 == pytest.approx(reference, rel=0.03)
    assert d2 == pytest.approx(reference, rel=0.08)
    # Timoshenko beam theory (clamping makes the 3-D answer slightly stiffer)
    g = 10.0 / (2 * 1.49)
    beam = LOAD * L**3 / (3 * 10.0 * H**4 / 12) + LOAD * L / (5 / 6 * g * H * H)
    assert reference == pytest.approx(beam, rel=0.06)


def test_full_integration_locks(reference):
    assert tip_deflection(2, False) < 0.65 * reference
    assert tip_deflection(4, False) < 0.8 * reference


def test_a_blend_with_a_tenth_on_the_gauss_points_barely_locks_at_nu_045():
    """The blend (kernels/hex8.py) with 10 % of the volumetric potential on the Gauss points,
    at the simplified knee's nu = 0.45, two elements through the depth: its tip deflection is
    within 5 % of the mean-dilatation element's (measured 0.907 against 0.941 of the 8-element
    reference), where full integration loses a fifth (0.748)."""
    md, blend, full = (tip_deflection(2, m, nu=0.45) for m in (True, 0.9, False))
    assert 0.95 * md < blend < md
    assert full < 0.82 * md
