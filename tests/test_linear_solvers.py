"""PCG (block-Jacobi, AMG) against the direct solver on a nearly incompressible problem."""

import numpy as np
import pytest
import warp as wp
from helpers import make_solver

from warpknee.fe.linear import make_linear_solver
from warpknee.geometry.generators import box_mesh
from warpknee.model import Ogden


def _compressed_block(divisions, seed: int, share: float = 1.0, device: str = "cpu"):
    """A 6 x 6 x 2.5 mm Ogden block (nu = 0.49) on a clamped base, its top pressed down by
    ``share`` of 0.2 mm (8 %), with the tangent at that equilibrium assembled and its
    Dirichlet rows applied. Returns the problem and the fixed dofs."""
    mesh = box_mesh((6.0, 6.0, 2.5), divisions, distortion=0.2, seed=seed)
    p = mesh.points
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(p[:, 2], 0.0)] = True
    top = np.isclose(p[:, 2], 2.5)
    fixed[top, 2] = True
    solver = make_solver(mesh, Ogden(E=10.0, nu=0.49), fixed, device=device)
    prob = solver.problem
    target = prob.zero_loads()
    target.displacement[top, 2] = -0.2 * share
    if share:
        solver.run_step("compress", target)
    prob.evaluate(solver.u, target, want_tangent=True)
    prob.matrix.apply_dirichlet(prob.fixed_dev)
    return prob, fixed


@pytest.mark.parametrize("preconditioner", ["block-jacobi", "amg"])
def test_pcg_matches_direct(preconditioner, device, rng):
    prob, fixed = _compressed_block((14, 14, 6), seed=2, device=device)
    b = rng.standard_normal((prob.n, 3)) * ~fixed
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


class _Csr:
    """A matrix in the one form DirectSolver.setup reads."""

    def __init__(self, a):
        self.a = a

    def to_scipy_csc(self):
        return self.a.tocsc()


def _solve_direct(a, b, **options):
    solver = make_linear_solver("direct", **options)
    solver.setup(_Csr(a))
    x = wp.zeros(len(b) // 3, dtype=wp.vec3d, device="cpu")
    stats = solver.solve(wp.array(b.reshape(-1, 3), dtype=wp.vec3d, device="cpu"), x)
    return x.numpy().reshape(-1), stats, solver


def test_direct_symmetric_mode_matches_partial_pivoting(rng):
    """The default symmetric-mode factorisation (minimum degree on A^T + A, diagonal pivots)
    gives the answer of COLAMD with partial pivoting on an FE tangent, with less fill."""
    import scipy.sparse as sp

    mesh = box_mesh((6.0, 6.0, 2.5), (10, 10, 4), distortion=0.2, seed=3)
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(mesh.points[:, 2], 0.0)] = True
    solver = make_solver(mesh, Ogden(E=10.0, nu=0.49), fixed)
    prob = solver.problem
    prob.evaluate(solver.u, prob.zero_loads(), want_tangent=True)
    prob.matrix.apply_dirichlet(prob.fixed_dev)
    a = sp.csc_matrix(prob.matrix.to_scipy())
    b = rng.standard_normal(a.shape[0])
    x_sym, stats, sym = _solve_direct(a, b)
    x_lu, _, lu = _solve_direct(a, b, ordering="COLAMD", diag_pivot_thresh=1.0, symmetric=False)
    assert sym.fallbacks == 0 and stats.relative_residual < 1e-12
    assert np.linalg.norm(x_sym - x_lu) <= 1e-10 * np.linalg.norm(x_lu)
    assert sym._lu.L.nnz + sym._lu.U.nnz < lu._lu.L.nnz + lu._lu.U.nnz


def test_direct_solver_pivots_off_a_zero_diagonal():
    """A symmetric indefinite matrix with zero diagonal entries (a saddle point) is still
    solved accurately: the threshold leaves the diagonal where its pivot is too small."""
    import scipy.sparse as sp

    k = sp.diags([4.0, 5.0, 6.0])
    b_ = sp.csr_matrix(np.array([[1.0, 2.0, 0.0], [0.0, 1.0, 3.0], [1.0, 0.0, 1.0]]))
    a = sp.bmat([[k, b_.T], [b_, None]]).tocsc()  # zero lower-right block
    b = np.arange(1.0, 7.0)
    x, stats, _ = _solve_direct(a, b)
    assert np.allclose(a @ x, b, rtol=0, atol=1e-12)
    assert stats.relative_residual < 1e-12


def _tangent(u_scale: float):
    """The tangent (Dirichlet rows applied, scipy CSC) of a compressed Ogden block at a share
    of 8 % compression."""
    import scipy.sparse as sp

    prob, _ = _compressed_block((10, 10, 4), seed=3, share=u_scale)
    return sp.csc_matrix(prob.matrix.to_scipy())


def test_nested_dissection_orders_whole_nodes_and_solves_as_minimum_degree(rng, monkeypatch):
    """Nested dissection (METIS, of the block graph; the default on large tangents) is a
    permutation that keeps each node's three dofs together; the solution matches SuperLU's minimum degree to
    round-off, and without pymetis the solver falls back to minimum degree."""
    from warpknee.fe.linear import ordering

    a = _tangent(1.0)
    b = rng.standard_normal(a.shape[0])
    perm = ordering.nested_dissection(a)
    assert np.array_equal(np.sort(perm), np.arange(a.shape[0]))
    assert np.array_equal(perm.reshape(-1, 3) % 3, np.tile(np.arange(3), (a.shape[0] // 3, 1)))
    assert np.all(np.diff(perm.reshape(-1, 3), axis=1) == 1)
    x_nd, stats, nd = _solve_direct(a, b, ordering="nested-dissection")
    assert nd._factored_perm is not None and stats.relative_residual < 1e-12
    # "auto", the default, takes it from nested_dissection_dofs unknowns on (100,000)
    assert _solve_direct(a, b)[2]._factored_perm is None
    assert _solve_direct(a, b, nested_dissection_dofs=a.shape[0])[2]._factored_perm is not None
    x_md, _, md = _solve_direct(a, b, ordering="MMD_AT_PLUS_A")
    assert md._factored_perm is None
    assert np.linalg.norm(x_nd - x_md) <= 1e-10 * np.linalg.norm(x_md)
    monkeypatch.setattr(ordering, "metis_available", lambda: False)
    x_fb, _, fb = _solve_direct(a, b, ordering="nested-dissection")
    assert fb._factored_perm is None and np.linalg.norm(x_fb - x_md) <= 1e-12 * np.linalg.norm(x_md)
