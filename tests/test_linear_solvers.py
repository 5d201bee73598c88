"""PCG (block-Jacobi, AMG) against the direct solver on a nearly incompressible problem."""

import numpy as np
import pytest
import warp as wp
from helpers import make_solver

from warpknee.fe.linear import make_linear_solver
from warpknee.geometry.generators import box_mesh
from warpknee.model import Ogden


@pytest.mark.parametrize("preconditioner", ["block-jacobi", "amg"])
def test_pcg_matches_direct(preconditioner, device, rng):
    mesh = box_mesh((6.0, 6.0, 2.5), (14, 14, 6), distortion=0.2, seed=2)
    p = mesh.points
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 2], 0.0)] = True
    top = np.isclose(p[:, 2], 2.5)
    fixed[top, 2] = True
    solver = make_solver(mesh, Ogden(E=10.0, nu=0.49), fixed, device=device)
    prob = solver.problem
    # the tangent at an equilibrium state of 8 % compression
    target = prob.zero_loads()
    target.displacement[top, 2] = -0.2
    solver.run_step("compress", target)
    prob.evaluate(solver.u, target, want_tangent=True)
    prob.matrix.apply_dirichlet(prob.fixed_dev)
    b = rng.standard_normal((mesh.n_nodes, 3)) * ~fixed
    rhs = wp.array(b, dtype=wp.vec3d, device=device)

    direct = make_linear_solver("direct")
    direct.setup(prob.matrix)
    x_ref = wp.zeros_like(rhs)
    direct.solve(rhs, x_ref)

    pcg = make_linear_solver("pcg", preconditioner=preconditioner, rtol=1e-11)
    pcg.setup(prob.matrix, prob.near_null_space())
    x = wp.zeros_like(rhs)
    stats = pcg.solve(rhs, x)
    assert stats.converged
    err = np.linalg.norm(x.numpy() - x_ref.numpy()) / np.linalg.norm(x_ref.numpy())
    assert err <= 1e-8
    if preconditioner == "amg":
        assert stats.iterations < 100
