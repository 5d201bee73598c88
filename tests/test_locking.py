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


def tip_deflection(n: int, mean_dilatation: bool) -> float:
    mesh = box_mesh((L, H, H), (5 * n, n, n))
    p = mesh.points
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 0], 0.0)] = True
    solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.49), fixed, mean_dilatation=mean_dilatation)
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
