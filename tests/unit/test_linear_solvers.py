"""PCG (block-Jacobi, AMG) against the direct solver on a nearly incompressible problem."""

import numpy as np
import pytest
import warp as wp
from helpers import make_solver

from warpknee.fe.linear import make_linear_solver, pardiso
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


def test_amg_gives_the_same_iterates_in_every_run(device, rng):
    """pyamg's spectral-radius estimates start from random vectors; seeded, two set-ups of the
    same matrix give bit-identical solutions (the same input, the same output), whatever the
    state numpy's global generator is left in, and that state is put back."""
    prob, fixed = _compressed_block((10, 10, 4), seed=5, device=device)
    rhs = wp.array(rng.standard_normal((prob.n, 3)) * ~fixed, dtype=wp.vec3d, device=device)
    solutions = []
    for seed in (1, 2):
        np.random.seed(seed)
        before = np.random.get_state()[1].copy()
        pcg = make_linear_solver("pcg", preconditioner="amg", rtol=1e-6)
        pcg.setup(prob.matrix, prob.near_null_space())
        assert np.array_equal(np.random.get_state()[1], before)
        x = wp.zeros_like(rhs)
        assert pcg.solve(rhs, x).converged
        solutions.append(x.numpy())
    assert np.array_equal(solutions[0], solutions[1])


class _Csr:
    """A matrix in the forms DirectSolver.setup reads: scalar CSC (SuperLU) and 3x3 blocks
    (PARDISO)."""

    def __init__(self, a):
        self.a = a
        self.shape = a.shape

    def to_scipy_csc(self):
        return self.a.tocsc()

    def to_scipy_bsr(self):
        b = self.a.tobsr(blocksize=(3, 3))
        b.sort_indices()
        return b


def _solve_direct(a, b, **options):
    """Solve with the direct solver, SuperLU unless ``backend`` says otherwise."""
    options.setdefault("backend", "superlu")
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


needs_mkl = pytest.mark.skipif(not pardiso.available(), reason="MKL's PARDISO is not installed")


@needs_mkl
def test_pardiso_matches_superlu_and_keeps_its_analysis(rng):
    """PARDISO's symmetric indefinite factorisation of an FE tangent gives SuperLU's answer;
    a second matrix of the same pattern reuses the analysis, a new pattern redoes it, and
    several right-hand sides are solved at once."""
    import scipy.sparse as sp

    a = _tangent(1.0)
    b = rng.standard_normal(a.shape[0])
    x_lu, _, _ = _solve_direct(a, b)
    x_pd, stats, solver = _solve_direct(a, b, backend="pardiso", precision="double")
    assert solver._lu is None and solver.fallbacks == 0 and stats.relative_residual < 1e-12
    assert np.linalg.norm(x_pd - x_lu) <= 1e-10 * np.linalg.norm(x_lu)
    assert solver._pardiso.inertia == (a.shape[0], 0)  # the tangent is positive definite here

    p = pardiso.Pardiso()
    p.factor(*pardiso.pardiso_matrix(a, symmetric=True))
    p.factor(*pardiso.pardiso_matrix(2.0 * a, symmetric=True))
    assert p.analyses == 1
    x2 = p.solve(np.column_stack([b, 3.0 * b]))
    assert np.allclose(x2, np.column_stack([x_lu, 3.0 * x_lu]) / 2.0, rtol=0, atol=1e-9 * np.abs(x_lu).max())
    pattern = a + sp.eye(a.shape[0], k=9, format="csc") + sp.eye(a.shape[0], k=-9, format="csc")
    p.factor(*pardiso.pardiso_matrix(pattern, symmetric=True))
    assert p.analyses == 2
    assert np.linalg.norm(pattern @ p.solve(b) - b) <= 1e-10 * np.linalg.norm(b)


@needs_mkl
def test_pardiso_saddle_point_and_unsymmetric_matrices():
    """A symmetric saddle point (zero diagonal block) is factorised as symmetric indefinite
    with its inertia counted; a non-symmetric matrix goes to the non-symmetric type."""
    import scipy.sparse as sp

    k = sp.diags([4.0, 5.0, 6.0])
    c = sp.csr_matrix(np.array([[1.0, 2.0, 0.0], [0.0, 1.0, 3.0], [1.0, 0.0, 1.0]]))
    a = sp.bmat([[k, c.T], [c, None]]).tocsc()
    b = np.arange(1.0, 7.0)
    x, stats, solver = _solve_direct(a, b, backend="pardiso", precision="double")
    assert np.allclose(a @ x, b, rtol=0, atol=1e-12) and solver.fallbacks == 0
    assert solver._pardiso.inertia == (3, 3) and solver._pardiso._mtype == pardiso.SYMMETRIC_INDEFINITE

    u = (a + sp.csc_matrix(([0.5], ([0], [4])), shape=a.shape)).tocsc()  # one entry above, none below
    x, stats, solver = _solve_direct(u, b, backend="pardiso", precision="double")
    assert solver._pardiso._mtype == pardiso.NONSYMMETRIC
    assert np.allclose(u @ x, b, rtol=0, atol=1e-12) and stats.relative_residual < 1e-12


@needs_mkl
def test_mixed_precision_refines_the_single_factor_to_the_double_answer(rng):
    """The "mixed" precision factorises in float32 and refines in float64: on an FE
    tangent (symmetric) and a non-symmetric variant of it, the answer has a residual below
    ``refine_tolerance`` and matches the double-precision factor's answer; the single factor
    alone is only float32-accurate, so the refinement is what gets it there."""
    import scipy.sparse as sp

    a = _tangent(1.0)
    n = a.shape[0]
    b = rng.standard_normal(n)
    skew = sp.random(n, n, density=2e-4, random_state=4, format="csc")
    for m in (a, (a + 0.05 * abs(a).max() * (skew - skew.T)).tocsc()):
        x_double, _, _ = _solve_direct(m, b, backend="pardiso", precision="double")
        x_mixed, stats, solver = _solve_direct(m, b, backend="pardiso", precision="mixed")
        assert solver._pardiso.precision == "single" and solver.precision_fallbacks == 0
        assert solver.refinement_solves >= 1
        assert stats.relative_residual <= 1e-10
        assert np.linalg.norm(x_mixed - x_double) <= 1e-8 * np.linalg.norm(x_double)
        single = solver._pardiso.solve(b)  # the factor's own answer, unrefined
        assert np.linalg.norm(m @ single - b) > 1e-12 * np.linalg.norm(b)


@needs_mkl
def test_a_stalled_refinement_factorises_in_double_precision(rng):
    """Where the single-precision factor cannot refine the answer (here: ill-conditioned
    beyond float32, a diagonal spanning 1e-12 to 1), the matrix is factorised again in double
    precision and its answer is the double factor's; the solver's later factorisations stay in
    double precision."""
    import scipy.sparse as sp

    a = _tangent(1.0)
    n = a.shape[0]
    d = sp.diags(np.logspace(-6, 0, n))
    m = (d @ a @ d).tocsc()  # symmetric, condition number about 1e12 times the tangent's
    b = rng.standard_normal(n)
    x_double, _, _ = _solve_direct(m, b, backend="pardiso", precision="double")
    x, stats, solver = _solve_direct(m, b, backend="pardiso", precision="mixed")
    assert solver.precision_fallbacks == 1 and solver._pardiso.precision == "double"
    assert np.array_equal(x, x_double)
    solver.setup(_Csr(a))  # the next tangent: factorised in double precision at once
    assert solver._pardiso.precision == "double" and solver.precision_fallbacks == 1
    with pytest.raises(ValueError, match="unknown direct-solver precision 'half'"):
        _solve_direct(a, b, backend="pardiso", precision="half")


@needs_mkl
def test_pardiso_failure_falls_back_to_superlu(rng, monkeypatch):
    """A PARDISO error is not the end of the solve: SuperLU with partial pivoting takes over."""
    a = _tangent(1.0)
    b = rng.standard_normal(a.shape[0])

    def fail(self, matrix, mtype):
        raise pardiso.PardisoError(-4, 22)

    monkeypatch.setattr(pardiso.Pardiso, "factor", fail)
    x, stats, solver = _solve_direct(a, b, backend="pardiso")
    assert solver.fallbacks == 1 and solver._lu is not None and stats.relative_residual < 1e-12


@needs_mkl
def test_auto_precision_is_double_on_small_tangents_and_mixed_on_large_ones(rng):
    """The default precision "auto" factorises in float64 below ``mixed_dofs`` unknowns (its
    answer that of precision "double" bit for bit) and in float32, refined, from there on."""
    a = _tangent(1.0)
    b = rng.standard_normal(a.shape[0])
    x_double, _, _ = _solve_direct(a, b, backend="pardiso", precision="double")
    x, _, solver = _solve_direct(a, b, backend="pardiso")
    assert solver.precision == "auto" and solver._pardiso.precision == "double"
    assert np.array_equal(x, x_double)
    x, stats, solver = _solve_direct(a, b, backend="pardiso", mixed_dofs=a.shape[0])
    assert solver._pardiso.precision == "single" and stats.relative_residual <= 1e-10


@needs_mkl
def test_pardiso_repeats_its_answers_bit_for_bit(rng):
    """The same matrix factorised again, by the same handle or a new one, gives the same answers
    bit for bit (PARDISO's conditional numerical reproducibility, iparm 33): on threads whose
    shares vary from call to call, the last digits of a stance run would otherwise vary too.
    The tangent is large enough (about 22,000 unknowns) for the factorisation to be split over
    threads."""
    import scipy.sparse as sp

    prob, _ = _compressed_block((24, 24, 12), seed=3, share=1.0)
    a = sp.csc_matrix(prob.matrix.to_scipy())
    b = rng.standard_normal(a.shape[0])
    answers = []
    for _ in range(3):
        solver = make_linear_solver("direct", backend="pardiso", precision="double")
        for _ in range(2):
            solver.setup(_Csr(a))
            x = wp.zeros(len(b) // 3, dtype=wp.vec3d, device="cpu")
            solver.solve(wp.array(b.reshape(-1, 3), dtype=wp.vec3d, device="cpu"), x)
            answers.append(x.numpy().copy())
    assert all(np.array_equal(x, answers[0]) for x in answers[1:])
    assert solver._pardiso._iparm[33] == 1
    fast = make_linear_solver("direct", backend="pardiso", precision="double", reproducible=False)
    fast.setup(_Csr(a))
    assert not fast._pardiso.reproducible  # iparm 33 left 0 (MKL writes its own value back)


def test_direct_backend_choice(monkeypatch):
    """The "auto" backend takes PARDISO for large matrices where MKL loads and SuperLU otherwise; an
    unknown backend, or PARDISO asked for without MKL, is a clear error."""
    from warpknee.fe.linear.direct import DirectSolver

    assert DirectSolver().backend_for(213_012) == ("pardiso" if pardiso.available() else "superlu")
    assert DirectSolver().backend_for(32_226) == "superlu"
    assert DirectSolver(backend="superlu").backend_for(213_012) == "superlu"
    with pytest.raises(ValueError, match="unknown direct-solver backend 'umfpack'"):
        DirectSolver(backend="umfpack")
    monkeypatch.setattr(pardiso, "available", lambda: False)
    assert DirectSolver().backend_for(213_012) == "superlu"
    with pytest.raises(RuntimeError, match="MKL is not installed"):
        DirectSolver(backend="pardiso")


@needs_mkl
def test_the_block_pattern_gives_the_scalar_pattern_s_matrices(rng):
    """``StablePattern`` read from 3x3 blocks (the solver's path: the assembled tangent's BSR)
    gives PARDISO the same matrices, entry for entry, and the same symmetry verdicts, as read
    from the scalar CSC, for a symmetric tangent, a non-symmetric one and a tangent whose
    structure grows; the block transpose and the gather kernels are split over threads."""
    import scipy.sparse as sp

    from warpknee.fe.launch import using_threads

    a = _tangent(1.0).tocsc()
    n = a.shape[0]
    skew = sp.random(n, n, density=2e-4, random_state=5, format="csc")
    unsym = (a + 0.01 * abs(a).max() * (skew - skew.T)).tocsc()
    grown = (a + sp.csc_matrix(([0.0, 0.0, 1e-3], ([0, n - 4, 5], [n - 4, 0, n - 2])), shape=a.shape)).tocsc()
    scalar, blocks = pardiso.StablePattern(), pardiso.StablePattern()
    for m in (a, unsym, grown, a):
        bsr = _Csr(m).to_scipy_bsr()
        m = bsr.tocsc()  # the same slots, every entry of every block, as the assembled tangent's CSC
        assert m.nnz == bsr.nnz
        with using_threads(3):
            sym = blocks.is_symmetric(bsr, 1e-10)
            assert sym == scalar.is_symmetric(m, 1e-10) == (abs(m - m.T).max() <= 1e-10 * abs(m).max())
            for want in {sym, False}:
                m1, t1 = scalar.matrix(m, want)
                m2, t2 = blocks.matrix(bsr, want)
                assert t1 == t2
                assert np.array_equal(m1.indptr, m2.indptr) and np.array_equal(m1.indices, m2.indices)
                assert np.array_equal(m1.data, m2.data)


@needs_mkl
def test_stable_pattern_keeps_slots_that_close_and_open(rng):
    """The pattern PARDISO factorises keeps the slots found nonzero since its last analysis:
    a matrix whose nonzeros lie within it is factorised on it (no new analysis), to round-off;
    a nonzero outside it grows the pattern, and the slots that stayed zero go when they
    exceed the slack. The symmetry check by transposed slots agrees with the direct one."""
    import scipy.sparse as sp

    a = _tangent(1.0).tocoo()
    n = a.shape[0]
    # two symmetric "contact" couplings between far-apart dofs, each a pair of slots that may hold zeros
    i, j = np.array([0, 5]), np.array([n - 7, n - 2])

    def with_values(c0: float, c1: float, grown: bool = False) -> sp.csc_matrix:
        """The matrix with the couplings c0, c1 in their slots; ``grown``: two more (zero) slots."""
        extra = np.array([1, n - 4]) if grown else np.zeros(0, dtype=int)
        rows, cols = np.r_[a.row, i, j, extra], np.r_[a.col, j, i, extra[::-1]]
        data = np.r_[a.data, c0, c1, c0, c1, np.zeros(extra.size)]
        return sp.csc_matrix((data, (rows, cols)), shape=a.shape)  # COO to CSC keeps explicit zeros

    b = rng.standard_normal(n)

    def run(slack: float, sequence) -> tuple[pardiso.StablePattern, pardiso.Pardiso]:
        pattern, solver = pardiso.StablePattern(slack=slack), pardiso.Pardiso()
        for c0, c1, analyses in sequence:
            m = with_values(c0, c1)
            assert m.nnz == a.nnz + 4  # every slot is there, some hold zeros
            assert pattern.is_symmetric(m, 1e-12)
            solver.factor(*pattern.matrix(m, symmetric=True))
            assert solver.analyses == analyses, (slack, c0, c1)
            assert np.linalg.norm(m @ solver.solve(b) - b) <= 1e-10 * np.linalg.norm(b)
        return pattern, solver

    # no slack: a slot that stayed zero goes at the next analysis
    pattern, _ = run(
        0.0, [(-50.0, 0.0, 1), (0.0, 0.0, 1), (-50.0, 0.0, 1), (0.0, -30.0, 2), (0.0, 0.0, 2), (-50.0, 0.0, 3)]
    )
    assert pattern._kept.sum() == np.count_nonzero(sp.triu(with_values(-50.0, 0.0)).data) + 0  # c1's slot gone
    # the default slack keeps both couplings' slots once each has been nonzero
    pattern, solver = run(0.1, [(-50.0, 0.0, 1), (0.0, -30.0, 2), (-50.0, 0.0, 2), (0.0, 0.0, 2), (-5.0, -3.0, 2)])
    # the structure grows (new slots, zero for now): the pattern carries over, no analysis
    grown = with_values(-5.0, -3.0, grown=True)
    solver.factor(*pattern.matrix(grown, symmetric=True))
    assert grown.nnz == a.nnz + 6 and solver.analyses == 2
    assert np.linalg.norm(grown @ solver.solve(b) - b) <= 1e-10 * np.linalg.norm(b)

    unsym = with_values(-50.0, 0.0)
    rows = np.repeat(np.arange(n), np.diff(unsym.indptr))  # CSC: the column of each entry
    off = np.flatnonzero((rows != unsym.indices) & (unsym.data != 0.0))
    unsym.data[off[3]] += 1.0  # one entry off its transpose
    assert not pattern.is_symmetric(unsym, 1e-12) and abs(unsym - unsym.T).max() > 0
