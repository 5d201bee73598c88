"""Newton: quadratic convergence, cutback, inverted elements."""

import numpy as np
import pytest
from helpers import make_solver

from warpknee.fe.newton import StepStats
from warpknee.fe.solid import InvertedElementError
from warpknee.geometry.generators import box_mesh
from warpknee.model import NeoHookean, Ogden


def _block(distortion=0.2):
    mesh = box_mesh((2.0, 2.0, 1.0), (4, 4, 3), distortion=distortion, seed=11)
    p = mesh.points
    bottom = np.isclose(p[:, 2], 0.0)
    top = np.isclose(p[:, 2], 1.0)
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[bottom] = True
    fixed[top] = True
    return mesh, top, fixed


@pytest.mark.parametrize(
    "material", [NeoHookean(E=10.0, nu=0.49), Ogden(E=10.0, nu=0.49, alpha=6.0)], ids=["neo-hookean", "ogden-a6"]
)
def test_quadratic_convergence_large_deformation(material):
    """20 % compression with 25 % shear in one increment: the error squares each iteration.

    Quadratic convergence shows as r_k+1 / r_k^2 staying bounded while r_k falls by orders of
    magnitude (for linear convergence that ratio would grow like 1 / r_k).
    """
    mesh, top, fixed = _block()
    solver = make_solver(mesh, material, fixed)
    target = solver.problem.zero_loads()
    target.displacement[top] = [0.25, 0.0, -0.2]
    stats = solver.run_step("crush and shear", target)
    assert stats.cutbacks == 0
    r = np.array(stats.increments[-1].residuals)
    r = r / r[0]
    assert r[-1] < 1e-11
    ratios = [r[k + 1] / r[k] ** 2 for k in range(len(r) - 1) if r[k] < 1e-1 and r[k + 1] > 1e-13]
    assert len(ratios) >= 2, r
    assert max(ratios) < 50.0, (r, ratios)


def test_cutback_recovers_from_inversion():
    """A step too large for one increment inverts elements; halving the increment recovers."""
    mesh, top, fixed = _block(0.0)
    solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)
    target = solver.problem.zero_loads()
    target.displacement[top, 2] = -0.7
    stats = solver.run_step("crush", target, increments=1)
    assert stats.cutbacks >= 1
    assert solver.u[top, 2] == pytest.approx(-0.7)


def test_every_increment_is_told_with_its_load_factor_and_failure():
    """``on_increment`` hears of each increment: the failed ones with why (an inverted element)
    and the load factor they aimed at, the converged ones in order up to the step's end."""
    mesh, top, fixed = _block(0.0)
    solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)
    target = solver.problem.zero_loads()
    target.displacement[top, 2] = -0.7
    told = []
    solver.on_increment = lambda name, t, iterations, seconds, failure: told.append((name, t, iterations, failure))
    stats = solver.run_step("crush", target, increments=1)
    failed = [c for c in told if c[3] is not None]
    done = [c for c in told if c[3] is None]
    assert len(failed) == stats.cutbacks >= 1 and all("inverted element" in c[3] for c in failed)
    assert failed[0][:2] == ("crush", 1.0)
    assert [c[1] for c in done] == [r.load_factor for r in stats.increments] and done[-1][1] == 1.0
    assert [c[2] for c in done] == [r.iterations for r in stats.increments]


def test_inverted_element_stops_with_its_id():
    mesh, top, fixed = _block(0.0)
    solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)
    solver.options.max_cutbacks = 0
    target = solver.problem.zero_loads()
    target.displacement[top, 2] = -1.2  # beyond the block's height
    with pytest.raises(InvertedElementError) as info:
        solver.run_step("crush", target)
    assert 0 <= info.value.element < mesh.n_elements
    assert "element" in str(info.value) and "inverted" in str(info.value)


def test_a_step_that_does_not_converge_names_the_worst_node_and_the_share_reached():
    """Two Newton iterations cannot finish 20 % compression with shear: the error says where
    the largest residual sits (through ``describe_node`` when set) and ``reached`` the share of
    the step done (none of it here: no cutbacks)."""
    from warpknee.fe.newton import ConvergenceError

    mesh, top, fixed = _block()
    solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)
    solver.options.max_iterations, solver.options.max_cutbacks = 2, 0
    target = solver.problem.zero_loads()
    target.displacement[top] = [0.25, 0.0, -0.2]
    solver.describe_node = lambda node: f"mesh node {node} at {mesh.points[node].round(2).tolist()}"
    with pytest.raises(ConvergenceError, match=r"largest .* N \(N mm on a rotation\) at mesh node \d+ at \["):
        solver.run_step("crush and shear", target)
    assert solver.reached == 0.0 and np.all(solver.u == 0.0)


def test_inverted_reference_mesh_is_reported():
    mesh, _, fixed = _block(0.0)
    mesh.hexes[5] = mesh.hexes[5][[4, 5, 6, 7, 0, 1, 2, 3]]  # turned inside out
    with pytest.raises(InvertedElementError, match="element 5 .* reference mesh"):
        make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)


def _crushed_block_first_step(force_N: float):
    """A block on a clamped base under ``force_N`` spread over its 2 x 2 mm top, and the first
    Newton step from the unloaded state: (mesh, solver, target, u0, evaluation at u0, step)."""
    mesh, top, _ = _block(0.0)
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[np.isclose(mesh.points[:, 2], 0.0)] = True
    solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)
    prob = solver.problem
    target = prob.zero_loads()
    target.force[top, 2] = -force_N / top.sum()
    u0 = np.zeros((prob.n, 3))
    ev = prob.evaluate(u0, target, want_tangent=True)
    du, _ = solver._solve(-ev.residual, StepStats("first step"))
    return mesh, solver, target, u0, ev, np.where(solver.free, du, 0.0)


def test_line_search_stops_near_the_energy_minimum_along_a_stiffening_step():
    """A block crushed by a large force: the material stiffens, so the first Newton step from
    the unloaded state overshoots far past the energy minimum along it. The line search returns
    a point where the directional derivative du . R is at most half its starting value (the
    overshoot it replaces leaves it above that), and Newton then converges from there."""
    # 6 MPa nominal on the 2 x 2 mm top: 60 % of E
    mesh, solver, target, u0, ev, du = _crushed_block_first_step(24.0)
    prob = solver.problem

    def s(v: np.ndarray) -> float:
        trial = prob.evaluate(v, target, want_tangent=False)
        return np.inf if trial.inverted else float(np.sum(du * trial.residual))

    s0 = float(np.sum(du * ev.residual))
    assert s0 < 0.0
    assert not abs(s(u0 + du)) <= 0.5 * abs(s0)  # the full step overshoots
    u1, kept = solver._line_search(u0, du, ev, target)
    assert kept is None  # a shortened step: its evaluation had no tangent
    assert abs(s(u1)) <= 0.5 * abs(s0)
    assert 0.0 < np.abs(u1).max() < np.abs(du).max()
    stats = solver.run_step("crush by force", target)
    assert stats.cutbacks == 0 and len(stats.increments) == 1
    # the crushed block carries the load: the internal forces at the clamped base sum to it
    reaction = solver.last.internal[np.isclose(mesh.points[:, 2], 0.0), 2].sum()
    assert reaction == pytest.approx(24.0, rel=1e-8)


def test_a_full_step_hands_its_evaluation_to_the_next_iteration():
    """A mild load: the full Newton step is taken, and the line search's evaluation there, made
    with the tangent, is the one the next iteration would make (residual and assembled matrix);
    Newton's iterates are the same with and without handing it on."""
    mesh, solver, target, u0, ev, du = _crushed_block_first_step(0.5)
    prob = solver.problem
    u1, kept = solver._line_search(u0, du, ev, target)
    assert kept is not None and np.array_equal(u1, u0 + du)
    matrix = prob.matrix.values.numpy().copy()
    fresh = prob.evaluate(u1, target, want_tangent=True)
    assert np.array_equal(kept.residual, fresh.residual)
    assert np.array_equal(matrix, prob.matrix.values.numpy())
    histories = []
    for hand_on in (True, False):
        _, solver, target, *_ = _crushed_block_first_step(0.5)
        solver.options.line_search_full_step_tangent = hand_on
        stats = solver.run_step("press", target)
        histories.append((stats.increments[-1].residuals, solver.u.copy(), solver.problem.timing["evaluations"]))
    (r_on, u_on, n_on), (r_off, u_off, n_off) = histories
    assert r_on == r_off and np.array_equal(u_on, u_off)
    assert n_on < n_off  # the evaluations saved


def test_line_search_out_of_evaluations_returns_a_tested_state_that_does_not_invert():
    """A block crushed by 50 MPa nominal (five times E): the first Newton step inverts elements
    from 15 % of its length. Bisection towards that bound runs out of its evaluations with
    the next point untested; the search returns the last tested length that neither inverts
    an element nor raises the energy, for every evaluation budget that tests one."""
    _, solver, target, u0, ev, du = _crushed_block_first_step(200.0)
    prob = solver.problem
    assert prob.evaluate(u0 + 0.2 * du, target, want_tangent=False).inverted
    assert not prob.evaluate(u0 + 0.1 * du, target, want_tangent=False).inverted
    s0 = float(np.sum(du * ev.residual))
    for evaluations in range(5, 10):  # 1, 1/2, 1/4 and 1/8 invert; 1/16 is the first that does not
        solver.options.line_search_evaluations = evaluations
        u1, _ = solver._line_search(u0, du, ev, target)
        trial = prob.evaluate(u1, target, want_tangent=False)
        assert not trial.inverted, evaluations
        assert s0 < np.sum(du * trial.residual) < 0.0 and np.abs(u1).max() >= 0.0625 * np.abs(du).max()


def test_iterations_of_failed_increments_are_counted():
    """Newton iterations spent in increments that fail are counted (``failed_iterations``), not
    lost: two iterations cannot finish 20 % compression with shear in one increment, so a step
    with three cutbacks fails four increments of two iterations each."""
    from warpknee.fe.newton import ConvergenceError, _IncrementFailed

    mesh, top, fixed = _block()
    solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)
    target = solver.problem.zero_loads()
    target.displacement[top] = [0.25, 0.0, -0.2]
    with pytest.raises(_IncrementFailed) as info:
        solver._increment(target, StepStats("x"), 1.0, max_iterations=2)
    assert info.value.iterations == 2
    solver.options.max_iterations, solver.options.max_cutbacks = 2, 3
    stats = StepStats("x")
    original = solver._increment

    def record(*args, **kwargs):
        try:
            return original(*args, **kwargs)
        except _IncrementFailed as exc:
            stats.failed_iterations += exc.iterations
            raise

    solver._increment = record
    with pytest.raises(ConvergenceError):
        solver.run_step("crush and shear", target)
    assert stats.failed_iterations == 8


def _damped(solver, share: float) -> list[float]:
    """Make every Newton correction ``share`` of the true one (a tangent ``1 / share`` too
    stiff): the residual then falls by about ``1 - share`` per iteration. Returns the list the
    relative residuals are recorded in."""
    solve = solver._solve
    seen: list[float] = []
    solver._solve = lambda rhs, stats: (lambda du, k: (share * du, k))(*solve(rhs, stats))
    solver.on_iteration = lambda t, it, r, lin: seen.append(r)
    solver.options.line_search = False
    return seen


def test_a_stalled_increment_fails_after_its_stall_window():
    """Corrections a thousandth of Newton's leave the residual where it was: with
    ``stall_iterations`` 6 the increment gives up at its 7th residual, not at max_iterations,
    and says it made no progress; with the stall test off it runs all 25."""
    from warpknee.fe.newton import ConvergenceError

    for window, spent, words in ((6, 7, "no progress in 6 iterations"), (0, 25, "no convergence in 25")):
        _, solver, target, *_ = _crushed_block_first_step(0.5)
        seen = _damped(solver, 1e-3)
        solver.options.max_iterations, solver.options.max_cutbacks = 25, 0
        solver.options.stall_iterations = window
        with pytest.raises(ConvergenceError, match=words):
            solver.run_step("stalled", target)
        assert len(seen) == spent
        assert np.all(solver.u == 0.0)  # a failed increment leaves the state it started from


def test_slow_steady_convergence_is_not_taken_for_a_stall():
    """Corrections half of Newton's: the residual halves each iteration, linear convergence
    that takes 20-odd iterations. The stall test (6 iterations, 10 %) lets it finish, with the
    same iterates as without it."""
    runs = []
    for window in (6, 0):
        _, solver, target, *_ = _crushed_block_first_step(0.5)
        seen = _damped(solver, 0.5)
        solver.options.rtol, solver.options.max_iterations = 1e-6, 40
        solver.options.stall_iterations = window
        stats = solver.run_step("slow", target)
        assert stats.cutbacks == 0 and stats.failed_iterations == 0
        runs.append((seen, solver.u.copy()))
    (seen6, u6), (seen0, u0) = runs
    assert len(seen6) > 15 and seen6 == seen0
    np.testing.assert_array_equal(u6, u0)


def test_stalled_compares_the_window_with_the_best_before_it():
    from warpknee.fe.newton import stalled

    assert not stalled([1.0, 0.5, 0.5, 0.5], 3, 0.9)  # the window holds the fall from 1 to 0.5
    assert stalled([1.0, 0.5, 0.5, 0.5, 0.5], 3, 0.9)
    assert not stalled([1.0, 0.5, 0.5, 0.5, 0.44], 3, 0.9)  # 12 % below the best: progress
    assert not stalled([1.0, 2.0, 2.0, 2.0, 2.0], 0, 0.9)  # off


def test_a_step_with_nothing_to_ramp_fails_without_repeating_itself():
    """A state solved again with the loads it has (``LoadState.same_as``: a re-anchored spring, a
    gap to close, a tighter tolerance) poses the whole problem in every increment: when it fails
    the step stops at once, saying so, instead of cutting back to the same problem; a step
    that does ramp its loads still cuts back."""
    from warpknee.fe.newton import ConvergenceError

    mesh, top, fixed = _block()
    solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)
    target = solver.problem.zero_loads()
    target.displacement[top] = [0.25, 0.0, -0.2]
    solver.run_step("crush and shear", target)
    assert solver.loads.same_as(target) and not solver.problem.zero_loads().same_as(target)
    converged = solver.u.copy()
    solver.u = converged + 0.02 * np.where(solver.free, 1.0, 0.0)  # off the equilibrium
    solver.options.max_iterations = 1
    iterations = []
    solver.on_iteration = lambda t, it, r, lin: iterations.append(t)
    with pytest.raises(ConvergenceError, match="with loads that do not change along it"):
        solver.run_step("again", target)
    assert iterations == [1.0]  # one increment, not max_cutbacks + 1 of them
    solver.u, solver.loads, iterations[:] = np.zeros_like(converged), solver.problem.zero_loads(), []
    solver.options.max_cutbacks = 2
    with pytest.raises(ConvergenceError, match="at load factor"):
        solver.run_step("crush and shear in one iteration", target)
    assert iterations == [1.0, 0.5, 0.25]


def test_a_loose_path_tolerance_ends_the_step_at_the_same_equilibrium_in_fewer_iterations():
    """``path_rtol``: the increments before a step's last end at the looser tolerance (their
    residuals above ``rtol``, below ``path_rtol``), the last one converges to ``rtol``, and the
    hyperelastic block ends where the step converged throughout ends, in fewer iterations."""
    mesh, top, fixed = _block()

    def crush(path_rtol):
        solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)
        solver.options.path_rtol = path_rtol
        target = solver.problem.zero_loads()
        target.displacement[top] = [0.25, 0.0, -0.3]
        return solver, solver.run_step("crush and shear", target, increments=4)

    tight, tight_stats = crush(None)
    loose, loose_stats = crush(1e-3)
    assert [rec.load_factor for rec in loose_stats.increments] == [0.25, 0.5, 0.75, 1.0]
    rtol = loose.options.rtol
    for rec, tight_rec in zip(loose_stats.increments[:-1], tight_stats.increments[:-1], strict=True):
        first = max(rec.residuals[0], 1e-300)
        assert rec.residuals[-1] > rtol * first  # stopped before the step's tolerance ...
        assert rec.iterations < tight_rec.iterations  # ... and so earlier
    last = loose_stats.increments[-1]
    assert last.residuals[-1] / last.residuals[0] < 1e-9
    assert loose_stats.newton_iterations < tight_stats.newton_iterations
    scale = float(np.abs(tight.u).max())
    assert np.abs(loose.u - tight.u).max() < 1e-8 * scale


def test_a_reused_factorisation_reaches_the_same_equilibrium_with_fewer_factorisations():
    """``factor_reuse_iterations``: each Newton iteration first solves its tangent by GMRES
    preconditioned with the last factorisation, factorising afresh only where GMRES does not
    reach its tolerance; the block ends where the solver factorising every iteration ends,
    with fewer factorisations, and each reused solve meets the tangent to its tolerance."""
    mesh, top, fixed = _block()

    def crush(reuse: int):
        solver = make_solver(mesh, NeoHookean(E=10.0, nu=0.45), fixed)
        solver.options.factor_reuse_iterations = reuse
        target = solver.problem.zero_loads()
        target.displacement[top] = [0.25, 0.0, -0.3]
        return solver, solver.run_step("crush and shear", target, increments=4)

    fresh, fresh_stats = crush(0)
    reused, reused_stats = crush(30)
    assert fresh.totals["factorisations"] == fresh_stats.newton_iterations  # the predictor and each correction
    assert reused.totals["factorisations"] < fresh.totals["factorisations"] / 2
    for rec in reused_stats.increments:
        assert rec.residuals[-1] / rec.residuals[0] < 1e-8
    scale = float(np.abs(fresh.u).max())
    assert np.abs(reused.u - fresh.u).max() < 1e-7 * scale
    # a reused solve meets the tangent to the tolerance: GMRES on the assembled matrix
    rhs = np.random.default_rng(3).normal(size=(reused.problem.n, 3))
    reused.problem.evaluate(reused.u, reused.loads, want_tangent=True)
    reused.problem.matrix.apply_dirichlet(reused.problem.fixed_dev)
    du, iterations = reused._solve_with_old_factor(rhs, StepStats("check"))
    b = np.where(reused.free, rhs, 0.0)
    residual = np.where(reused.free, reused._tangent_product(du), 0.0) - b
    assert 0 < iterations <= 30 and np.linalg.norm(residual) <= 1e-7 * np.linalg.norm(b)
