"""Homogeneous compression and tension of a block against closed forms, and the patch test."""

import numpy as np
import pytest
from closed_forms import cauchy, compressed_by_pressure, uniaxial
from helpers import make_solver

from warpknee.geometry.generators import box_mesh
from warpknee.model import NeoHookean, Ogden

SIZE = (1.0, 1.2, 0.8)


def _rollers(mesh, confined: bool):
    p = mesh.points
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 0], 0.0), 0] = True
    fixed[np.isclose(p[:, 1], 0.0), 1] = True
    fixed[np.isclose(p[:, 2], 0.0), 2] = True
    top = np.isclose(p[:, 2], SIZE[2])
    fixed[top, 2] = True
    if confined:
        fixed[np.isclose(p[:, 0], SIZE[0]), 0] = True
        fixed[np.isclose(p[:, 1], SIZE[1]), 1] = True
    return fixed, top


MATERIALS = [
    lambda e, nu: NeoHookean(E=e, nu=nu),
    lambda e, nu: Ogden(E=e, nu=nu, alpha=2.0),
    lambda e, nu: Ogden(E=e, nu=nu, alpha=6.0),
]


@pytest.mark.parametrize("make", MATERIALS, ids=["neo-hookean", "ogden-a2", "ogden-a6"])
@pytest.mark.parametrize("e_mod", [10.0, 18.0])
@pytest.mark.parametrize("nu", [0.45, 0.49])
@pytest.mark.parametrize("confined", [False, True], ids=["uniaxial", "confined"])
def test_block_against_closed_form(make, e_mod, nu, confined):
    material = make(e_mod, nu)
    mesh = box_mesh(SIZE, (2, 2, 2), distortion=0.25, seed=3)
    fixed, top = _rollers(mesh, confined)
    solver = make_solver(mesh, material, fixed)
    area0 = SIZE[0] * SIZE[1]
    for stretch in (0.8, 0.9, 1.1, 1.2):
        target = solver.problem.zero_loads()
        target.displacement[top, 2] = (stretch - 1.0) * SIZE[2]
        solver.run_step(f"stretch {stretch}", target, increments=2)
        force = solver.last.internal[top, 2].sum()
        if confined:
            sig = cauchy(material, (1.0, 1.0, stretch))
            expected, lateral = sig[2] * area0, 1.0
        else:
            lateral, s_axial = uniaxial(material, stretch)
            expected = s_axial * lateral**2 * area0
        assert force == pytest.approx(expected, rel=1e-6)  # issue asks for <= 0.1 %
        side = np.isclose(mesh.points[:, 0], SIZE[0])
        fe_lateral = 1.0 + solver.u[side, 0].mean() / SIZE[0]
        assert fe_lateral == pytest.approx(lateral, rel=1e-8)
        # reset to the reference state for the next stretch
        solver.run_step("unload", solver.problem.zero_loads(), increments=2)


@pytest.mark.parametrize("make", MATERIALS[:2], ids=["neo-hookean", "ogden-a2"])
def test_follower_pressure_uniaxial(make):
    """A pressure on the top face acts on the current area: axial Cauchy stress = -p."""
    material = make(10.0, 0.45)
    mesh = box_mesh(SIZE, (2, 2, 2), distortion=0.2, seed=5)
    fixed, top = _rollers(mesh, False)
    fixed[top, 2] = False
    faces = mesh.surface_from_nodes(np.flatnonzero(top))
    solver = make_solver(mesh, material, fixed, faces=faces)
    target = solver.problem.zero_loads()
    target.pressure[:] = 2.0
    solver.run_step("press", target, increments=3)
    axial, lateral = compressed_by_pressure(material, 2.0)
    assert 1.0 + solver.u[top, 2].mean() / SIZE[2] == pytest.approx(axial, rel=1e-7)
    side = np.isclose(mesh.points[:, 0], SIZE[0])
    assert 1.0 + solver.u[side, 0].mean() / SIZE[0] == pytest.approx(lateral, rel=1e-7)


@pytest.mark.parametrize("make", MATERIALS, ids=["neo-hookean", "ogden-a2", "ogden-a6"])
@pytest.mark.parametrize("mean_dilatation", [True, False, 0.7], ids=["mean-dilatation", "full", "blend-0.7"])
def test_patch_test_distorted_mesh(make, mean_dilatation, rng):
    """Boundary nodes on an affine map: interior nodes and stresses reproduce it to round-off."""
    material = make(12.0, 0.49)
    mesh = box_mesh((1.0, 1.0, 1.0), (4, 4, 4), distortion=0.25, seed=7)
    p = mesh.points
    boundary = np.any(np.isclose(p, 0.0) | np.isclose(p, 1.0), axis=1)
    grad = 0.15 * rng.standard_normal((3, 3))
    u_exact = p @ grad.T
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[boundary] = True
    solver = make_solver(mesh, material, fixed, mean_dilatation=mean_dilatation)
    target = solver.problem.zero_loads()
    target.displacement[:] = u_exact
    solver.run_step("affine", target, increments=2)
    assert np.abs(solver.u - u_exact).max() <= 1e-10
    prob = solver.problem
    prob.u.assign(solver.u)
    sig = prob.solid.fields(prob.u).cauchy
    assert np.abs(sig - sig[0]).max() <= 1e-9 * np.abs(sig).max()
    expected = np.linalg.eigvalsh(sig[0])
    f = np.eye(3) + grad
    assert np.sort(cauchy(material, np.sqrt(np.linalg.eigvalsh(f @ f.T)))) == pytest.approx(expected, rel=1e-9)
